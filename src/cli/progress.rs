//! Progress bars for long-running commands (hidden when stderr is not a terminal).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` frames (a spinner when the count is unknown) showing frames per second.
pub fn frames(len: Option<usize>, what: &str) -> ProgressBar {
    let bar = match len {
        Some(n) => ProgressBar::new(n as u64),
        None => ProgressBar::new_spinner(),
    };
    let template = match len {
        Some(_) => "{msg} [{bar:30}] {pos}/{len} frames  {per_sec}  eta {eta}",
        None => "{msg} {spinner} {pos} frames  {per_sec}",
    };
    bar.set_style(
        ProgressStyle::with_template(template)
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}
