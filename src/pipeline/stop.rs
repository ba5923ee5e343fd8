//! Stopping a run early and cleanly: [`StopOnFlag`] ends a source's stream once a flag is set
//! (by a signal handler, say), so the pipeline drains the frames in flight, writes them and
//! finishes every sink exactly as at the end of the stream.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::Result;
use crate::frame::EnvFrame;
use crate::source::EnvSource;

/// A source that ends its stream, before reading another frame, once `stop` is set.
pub struct StopOnFlag<S> {
    inner: S,
    stop: Arc<AtomicBool>,
    stopped: bool,
}

impl<S: EnvSource> StopOnFlag<S> {
    /// `inner`, ending early once `stop` is set.
    pub fn new(inner: S, stop: Arc<AtomicBool>) -> Self {
        StopOnFlag {
            inner,
            stop,
            stopped: false,
        }
    }

    /// Whether the stream was cut short by the flag.
    pub fn stopped(&self) -> bool {
        self.stopped
    }
}

impl<S: EnvSource> EnvSource for StopOnFlag<S> {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        if self.stopped || self.stop.load(Ordering::SeqCst) {
            self.stopped = true;
            return Ok(None);
        }
        self.inner.next_frame()
    }

    fn frame_rate(&self) -> f64 {
        self.inner.frame_rate()
    }

    fn len_hint(&self) -> Option<usize> {
        if self.stopped {
            Some(0)
        } else {
            self.inner.len_hint()
        }
    }

    fn describe(&self) -> String {
        self.inner.describe()
    }

    fn size(&self) -> Option<(u32, u32)> {
        self.inner.size()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::synthetic::{SyntheticConfig, SyntheticSource};

    #[test]
    fn the_stream_ends_once_the_flag_is_set() {
        let sky = SyntheticSource::new(SyntheticConfig {
            width: 8,
            height: 4,
            frames: 10,
            ..Default::default()
        })
        .unwrap();
        let flag = Arc::new(AtomicBool::new(false));
        let mut s = StopOnFlag::new(sky, Arc::clone(&flag));
        assert!(s.next_frame().unwrap().is_some());
        flag.store(true, Ordering::SeqCst);
        assert!(s.next_frame().unwrap().is_none());
        assert!(s.stopped());
        assert_eq!(s.len_hint(), Some(0));
    }
}
