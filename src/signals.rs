//! SIGINT and SIGTERM (Ctrl-C; Slurm or Kubernetes at a time limit): the
//! first one asks every run to stop stepping, write its summary marked
//! incomplete and finish its recording; a second one exits at once.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use signal_hook::consts::{SIGINT, SIGTERM};

/// Per signal: whether it came; and whether any came.
struct Flags {
    int: Arc<AtomicBool>,
    term: Arc<AtomicBool>,
    any: Arc<AtomicBool>,
}

static FLAGS: OnceLock<Flags> = OnceLock::new();

/// Install the handlers (once, at start-up).
pub fn install() -> std::io::Result<()> {
    let flags = FLAGS.get_or_init(|| Flags {
        int: Arc::new(AtomicBool::new(false)),
        term: Arc::new(AtomicBool::new(false)),
        any: Arc::new(AtomicBool::new(false)),
    });
    for (sig, own) in [(SIGINT, &flags.int), (SIGTERM, &flags.term)] {
        // Registered first, so it sees `any` as it was before this signal:
        // it exits only on the second one.
        signal_hook::flag::register_conditional_shutdown(
            sig,
            exit_code_of(sig),
            Arc::clone(&flags.any),
        )?;
        signal_hook::flag::register(sig, Arc::clone(&flags.any))?;
        signal_hook::flag::register(sig, Arc::clone(own))?;
    }
    Ok(())
}

/// The signal that asked us to stop, if one did (SIGTERM when both came).
pub fn received() -> Option<i32> {
    let flags = FLAGS.get()?;
    if flags.term.load(Ordering::SeqCst) {
        Some(SIGTERM)
    } else if flags.int.load(Ordering::SeqCst) {
        Some(SIGINT)
    } else {
        None
    }
}

/// `SIGINT` / `SIGTERM` / `signal N`.
pub fn name(sig: i32) -> String {
    match sig {
        SIGINT => "SIGINT".into(),
        SIGTERM => "SIGTERM".into(),
        other => format!("signal {other}"),
    }
}

/// The shell's exit status for a run stopped by `sig`: 128 + sig (130 for
/// SIGINT, 143 for SIGTERM).
pub fn exit_code_of(sig: i32) -> i32 {
    128 + sig
}

/// The error text of a run stopped by `sig`.
pub fn interrupted_text(sig: i32) -> String {
    format!("interrupted by {}", name(sig))
}
