//! Rectangles of the image rendered on their own and put back together: a [`Region`] (any
//! rectangle of whole pixels, `--region`), the partition of an image into `n` tiles of whole
//! rows (`--tile i/n`), and the check that a set of regions covers an image exactly once
//! ([`check_cover`]), which `dynibl assemble` makes before it pastes tiles into whole frames.
//!
//! A region renders the same shading points, keyed by the same global point indices, as the
//! whole image does for those pixels (see [`crate::estimator::ShadingPoints::build_region`]),
//! so that tiles put back together are the single-process image bit for bit wherever no
//! estimator reads across a tile's edge.

use crate::error::{Error, Result};

/// A rectangle of pixels `x0 ≤ x < x1`, `y0 ≤ y < y1` of an image, pixel (0, 0) at the top left.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Region {
    /// The first column.
    pub x0: u32,
    /// The first row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl Region {
    /// The whole `width × height` image.
    pub fn full(width: u32, height: u32) -> Self {
        Region {
            x0: 0,
            y0: 0,
            x1: width,
            y1: height,
        }
    }

    /// Tile `index` of `count` of a `width × height` image: the image cut into `count` bands
    /// of whole rows, band `i` holding rows `⌊i·H/n⌋ ≤ y < ⌊(i+1)·H/n⌋` (their heights differ
    /// by at most one row).
    ///
    /// # Errors
    /// [`Error::Config`] naming `--tile` when `count` is 0, `index ≥ count`, or there are more
    /// tiles than rows.
    pub fn tile(index: u32, count: u32, width: u32, height: u32) -> Result<Self> {
        if count == 0 || index >= count {
            return Err(Error::config(
                "--tile",
                format!("{index}/{count}: give I/N with 0 ≤ I < N"),
            ));
        }
        if count > height {
            return Err(Error::config(
                "--tile",
                format!(
                    "{count} tiles of a {width}x{height} image: tiles are bands of whole rows, \
                     so at most {height}"
                ),
            ));
        }
        let row = |i: u32| (u64::from(i) * u64::from(height) / u64::from(count)) as u32;
        Ok(Region {
            x0: 0,
            y0: row(index),
            x1: width,
            y1: row(index + 1),
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.x1.saturating_sub(self.x0)
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.y1.saturating_sub(self.y0)
    }

    /// Pixels in the region.
    pub fn pixel_count(&self) -> u64 {
        u64::from(self.width()) * u64::from(self.height())
    }

    /// Whether this is the whole `width × height` image.
    pub fn is_full(&self, width: u32, height: u32) -> bool {
        *self == Region::full(width, height)
    }

    /// Checks that the region is not empty and lies inside a `width × height` image.
    ///
    /// # Errors
    /// [`Error::Config`] naming `flag`.
    pub fn check_inside(&self, width: u32, height: u32, flag: &'static str) -> Result<()> {
        if self.x0 >= self.x1 || self.y0 >= self.y1 {
            return Err(Error::config(
                flag,
                format!("{self} is empty: give x0 < x1 and y0 < y1"),
            ));
        }
        if self.x1 > width || self.y1 > height {
            return Err(Error::config(
                flag,
                format!("{self} reaches outside the {width}x{height} image"),
            ));
        }
        Ok(())
    }
}

/// `x0,y0,x1,y1`, as `--region` takes it and the EXR attribute `dynibl.region` stores it.
impl std::fmt::Display for Region {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{},{},{}", self.x0, self.y0, self.x1, self.y1)
    }
}

impl std::str::FromStr for Region {
    type Err = String;

    /// Parses `x0,y0,x1,y1` (four non-negative integers).
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let values: Vec<u32> = s
            .split(',')
            .map(|v| v.trim().parse::<u32>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| format!("`{s}` is not x0,y0,x1,y1 (four whole numbers of pixels)"))?;
        match values[..] {
            [x0, y0, x1, y1] => Ok(Region { x0, y0, x1, y1 }),
            _ => Err(format!(
                "`{s}` is not x0,y0,x1,y1 (four whole numbers of pixels)"
            )),
        }
    }
}

/// Parses `I/N` (tile `I` of `N`, `0 ≤ I < N`), as `--tile` takes it.
///
/// # Errors
/// A message naming the text when it is not two whole numbers with `I < N`.
pub fn parse_tile(s: &str) -> std::result::Result<(u32, u32), String> {
    let bad = || format!("`{s}` is not I/N (tile I of N, counted from 0, e.g. 2/4)");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n) = (
        i.trim().parse::<u32>().map_err(|_| bad())?,
        n.trim().parse::<u32>().map_err(|_| bad())?,
    );
    if n == 0 || i >= n {
        return Err(format!("`{s}`: give I/N with 0 ≤ I < N"));
    }
    Ok((i, n))
}

/// Checks that `regions` (each named by `names[k]`, e.g. its file) cover the `width × height`
/// image exactly once: every region inside the image, no two overlapping, every pixel in one.
///
/// # Errors
/// [`Error::Config`] naming the region outside the image, the first two that overlap, or a
/// pixel no region covers.
pub fn check_cover(regions: &[Region], names: &[String], width: u32, height: u32) -> Result<()> {
    const FLAG: &str = "tiles";
    for (r, name) in regions.iter().zip(names) {
        r.check_inside(width, height, FLAG)
            .map_err(|e| Error::config(FLAG, format!("{name}: {e}")))?;
    }
    for (a, (ra, na)) in regions.iter().zip(names).enumerate() {
        for (rb, nb) in regions.iter().zip(names).skip(a + 1) {
            if ra.x0 < rb.x1 && rb.x0 < ra.x1 && ra.y0 < rb.y1 && rb.y0 < ra.y1 {
                return Err(Error::config(
                    FLAG,
                    format!("{na} (region {ra}) and {nb} (region {rb}) overlap"),
                ));
            }
        }
    }
    let covered: u64 = regions.iter().map(Region::pixel_count).sum();
    let total = u64::from(width) * u64::from(height);
    if covered != total {
        // Disjoint regions inside the image with fewer pixels leave one out: find it.
        let missing = (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .find(|&(x, y)| {
                !regions
                    .iter()
                    .any(|r| (r.x0..r.x1).contains(&x) && (r.y0..r.y1).contains(&y))
            });
        let at = missing.map_or(String::new(), |(x, y)| {
            format!("; pixel ({x}, {y}) is in none")
        });
        return Err(Error::config(
            FLAG,
            format!(
                "the tiles cover {covered} of the {width}x{height} image's {total} pixels{at}: \
                 a tile is missing"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_partition_the_rows_exactly_once() {
        for (w, h) in [(64, 48), (7, 5), (1920, 1080)] {
            for n in 1..=h.min(70) {
                let tiles: Vec<Region> = (0..n)
                    .map(|i| Region::tile(i, n, w, h).expect("a tile"))
                    .collect();
                let names: Vec<String> = (0..n).map(|i| format!("tile {i}")).collect();
                check_cover(&tiles, &names, w, h).expect("a cover");
                let heights: Vec<u32> = tiles.iter().map(Region::height).collect();
                let (lo, hi) = (heights.iter().min().unwrap(), heights.iter().max().unwrap());
                assert!(hi - lo <= 1, "{w}x{h} in {n}: {heights:?}");
            }
        }
    }

    #[test]
    fn bad_tiles_and_regions_are_refused() {
        assert!(Region::tile(4, 4, 64, 48).is_err());
        assert!(Region::tile(0, 0, 64, 48).is_err());
        assert!(Region::tile(0, 49, 64, 48).is_err());
        assert!(parse_tile("3/3").is_err());
        assert!(parse_tile("a/3").is_err());
        assert_eq!(parse_tile("2/4"), Ok((2, 4)));
        assert!("1,2,3".parse::<Region>().is_err());
        let r: Region = "8,0,4,10".parse().expect("parses");
        assert!(r.check_inside(64, 48, "--region").is_err());
        let r: Region = "0,0,65,10".parse().expect("parses");
        assert!(r.check_inside(64, 48, "--region").is_err());
        assert_eq!("1,2,3,4".parse::<Region>().unwrap().to_string(), "1,2,3,4");
    }

    #[test]
    fn gaps_and_overlaps_are_named() {
        let names: Vec<String> = ["a", "b"].iter().map(|s| s.to_string()).collect();
        let gap = [Region::full(4, 2), "0,3,4,4".parse().unwrap()];
        let e = check_cover(&gap, &names, 4, 4).unwrap_err().to_string();
        assert!(e.contains("pixel (0, 2)"), "{e}");
        let overlap = [Region::full(4, 3), "0,2,4,4".parse().unwrap()];
        let e = check_cover(&overlap, &names, 4, 4).unwrap_err().to_string();
        assert!(
            e.contains("a (region 0,0,4,3) and b (region 0,2,4,4) overlap"),
            "{e}"
        );
    }
}
