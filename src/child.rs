//! Child `destine` processes: libsumo holds one simulation per process, so
//! `suite --jobs N` and `harvest --jobs N` run each job in a child of their
//! own and read back what it wrote.

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Command, ExitStatus, Stdio};

/// A `destine` command line for a child: this executable with `args`,
/// stdin and stdout closed (stderr stays, for the child's warnings).
pub fn destine_command() -> Result<Command, String> {
    let exe = std::env::current_exe().map_err(|e| format!("finding destine itself: {e}"))?;
    let mut cmd = Command::new(exe);
    cmd.stdin(Stdio::null()).stdout(Stdio::null());
    Ok(cmd)
}

/// Starts `cmd` and waits for it. A SIGINT/SIGTERM this process receives
/// meanwhile is passed on to the child once, which then ends its job as a
/// signalled run does. `None`: the status could not be read.
pub fn run_to_end(mut cmd: Command) -> Result<Option<ExitStatus>, String> {
    let mut child = cmd
        .spawn()
        .map_err(|e| format!("starting its process: {e}"))?;
    let mut forwarded = false;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Ok(Some(status)),
            Ok(None) => {}
            Err(_) => return Ok(None),
        }
        if let (Some(sig), false) = (crate::signals::received(), forwarded) {
            forwarded = true;
            let _ = Command::new("kill")
                .arg(format!("-{sig}"))
                .arg(child.id().to_string())
                .status();
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Runs `cmd` to its end ([`run_to_end`]) and parses the JSON it left at
/// `result` (removed afterwards); the error says why there is none (a child
/// killed by the signal passed on to it, before it could catch it, reads
/// `interrupted by SIGTERM` as one that caught it does).
pub fn run_for_json<T: serde::de::DeserializeOwned>(
    cmd: Command,
    result: &Path,
) -> Result<T, String> {
    let _ = std::fs::remove_file(result);
    let status = run_to_end(cmd)?;
    let read = std::fs::read_to_string(result)
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str::<T>(&t).map_err(|e| e.to_string()));
    let _ = std::fs::remove_file(result);
    read.map_err(|e| {
        // Killed by the very signal passed on to it, before it could catch
        // it (still starting up): it was cut short like the jobs in flight.
        if let Some(sig) =
            crate::signals::received().filter(|&sig| status.and_then(|s| s.signal()) == Some(sig))
        {
            return crate::signals::interrupted_text(sig);
        }
        format!(
            "its process ({}) left no result ({e})",
            status.map_or_else(|| "status unknown".to_string(), |s| s.to_string())
        )
    })
}
