//! SIGINT and SIGTERM: the first one asks the run to stop — the source stops reading, the
//! frames in flight are rendered and written, every output is finished (a video gets its
//! trailer, no temporary file stays behind) and the command exits with 128 + the signal's
//! number (130 for SIGINT, 143 for SIGTERM). A second signal exits at once with that status.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM};

/// The signals a run stops on; set by the signal handlers, read by the run.
#[derive(Clone, Debug)]
pub struct Interrupt {
    stop: Arc<AtomicBool>,
    signal: Arc<AtomicUsize>,
}

impl Interrupt {
    /// Installs the handlers of SIGINT and SIGTERM. Where they cannot be installed (never on
    /// Linux), the signals keep their default action and a warning says so.
    pub fn install() -> Self {
        let interrupt = Interrupt {
            stop: Arc::new(AtomicBool::new(false)),
            signal: Arc::new(AtomicUsize::new(0)),
        };
        for signal in [SIGINT, SIGTERM] {
            // The actions run in the order registered: the shutdown sees the flag of the
            // signals before this one, so only a second signal exits at once.
            let installed = signal_hook::flag::register_conditional_shutdown(
                signal,
                128 + signal,
                Arc::clone(&interrupt.stop),
            )
            .and_then(|_| {
                signal_hook::flag::register_usize(
                    signal,
                    Arc::clone(&interrupt.signal),
                    signal as usize,
                )
            })
            .and_then(|_| signal_hook::flag::register(signal, Arc::clone(&interrupt.stop)));
            if let Err(e) = installed {
                tracing::warn!("cannot handle signal {signal} ({e}); it ends the run at once");
            }
        }
        interrupt
    }

    /// The flag the first signal sets.
    pub fn flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.stop)
    }

    /// The signal that asked the run to stop, if one did.
    pub fn received(&self) -> Option<Signal> {
        if !self.stop.load(Ordering::SeqCst) {
            return None;
        }
        Some(match self.signal.load(Ordering::SeqCst) as i32 {
            SIGTERM => Signal::Term,
            _ => Signal::Int,
        })
    }
}

/// A signal that stops a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Signal {
    /// SIGINT (Ctrl-C).
    Int,
    /// SIGTERM.
    Term,
}

impl Signal {
    /// The signal's name.
    pub fn name(self) -> &'static str {
        match self {
            Signal::Int => "SIGINT",
            Signal::Term => "SIGTERM",
        }
    }

    /// The conventional exit status of a command stopped by the signal: 128 + its number.
    pub fn exit_status(self) -> u8 {
        match self {
            Signal::Int => 128 + SIGINT as u8,
            Signal::Term => 128 + SIGTERM as u8,
        }
    }
}
