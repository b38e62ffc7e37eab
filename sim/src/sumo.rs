//! Finding and launching the `sumo` server.
//!
//! Lookup order for the binary: an explicit `--sumo PATH`, then
//! `$SUMO_HOME/bin/sumo`, then the project virtualenv
//! (`<venv>/lib/python3*/site-packages/sumo/bin/sumo`, where `<venv>` is
//! `$DESTINE_VENV` or a `.venv` in the current folder or one above it, or
//! beside the running executable), then `sumo` on `PATH`. The virtualenv's
//! `bin/sumo` is only a Python wrapper and is never used.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};

use crate::traci::{
    ConnectOptions, Connection, FatalError, StepObservation, TraciError, VehicleFollower,
};

/// The command that installs SUMO for this project.
pub const INSTALL_HINT: &str =
    "run `make setup` in the destine checkout (installs eclipse-sumo 1.28.0 into .venv), or set SUMO_HOME, or pass --sumo PATH";

#[derive(Debug, thiserror::Error)]
pub enum SumoError {
    #[error("no SUMO binary found (looked at {looked}); {hint}", hint = INSTALL_HINT)]
    NotFound { looked: String },
    #[error("--sumo {0}: no such file")]
    BadPath(PathBuf),
    #[error("scenario {0}: no such file")]
    MissingConfig(PathBuf),
    #[error("could not start {binary}: {source}")]
    Spawn {
        binary: PathBuf,
        source: std::io::Error,
    },
    #[error("could not create the SUMO log {path}: {source}")]
    Log {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("could not find a free TCP port: {0}")]
    Port(std::io::Error),
    #[error("sumo exited early ({status}); {}", describe_tail(log, tail))]
    Exited {
        status: String,
        log: PathBuf,
        tail: String,
    },
    #[error("TraCI: {0}")]
    Traci(#[from] TraciError),
    /// The in-process backend: not built, already open, rejected scenario.
    #[error(transparent)]
    Libsumo(#[from] crate::libsumo::LibsumoError),
}

/// What sumo's log says: its last lines, or that it is empty.
fn describe_tail(log: &Path, tail: &str) -> String {
    if tail.trim().is_empty() {
        format!("it wrote nothing to its log {}", log.display())
    } else {
        format!("its last lines ({}):\n{tail}", log.display())
    }
}

/// Where SUMO is: the real binary and the SUMO_HOME it needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SumoInstall {
    pub binary: PathBuf,
    /// The SUMO_HOME to give the process (data files, schemas), if known.
    pub home: Option<PathBuf>,
}

impl SumoInstall {
    /// A sibling tool of the binary (`netconvert`, `netgenerate`, ...).
    pub fn tool(&self, name: &str) -> PathBuf {
        match self.binary.parent() {
            Some(dir) => dir.join(name),
            None => PathBuf::from(name),
        }
    }
}

fn venv_sumo_home(venv: &Path) -> Option<PathBuf> {
    let lib = venv.join("lib");
    let mut entries: Vec<PathBuf> = std::fs::read_dir(&lib)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("python3"))
        })
        .collect();
    entries.sort();
    entries
        .into_iter()
        .map(|p| p.join("site-packages").join("sumo"))
        .find(|home| home.join("bin").join("sumo").is_file())
}

/// The project virtualenvs to look in, in order.
fn venv_candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(v) = std::env::var_os("DESTINE_VENV") {
        out.push(PathBuf::from(v));
    }
    let mut roots = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.push(cwd);
    }
    if let Ok(exe) = std::env::current_exe() {
        roots.push(exe);
    }
    roots.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    for root in roots {
        for dir in root.ancestors() {
            let venv = dir.join(".venv");
            if !out.contains(&venv) {
                out.push(venv);
            }
        }
    }
    out
}

/// Find the SUMO binary (see the module docs for the order).
pub fn find_sumo(explicit: Option<&Path>) -> Result<SumoInstall, SumoError> {
    if let Some(p) = explicit {
        if !p.is_file() {
            return Err(SumoError::BadPath(p.to_path_buf()));
        }
        let home = p
            .parent()
            .and_then(Path::parent)
            .filter(|h| h.join("data").is_dir())
            .map(Path::to_path_buf);
        return Ok(SumoInstall {
            binary: p.to_path_buf(),
            home,
        });
    }
    let mut looked = Vec::new();
    if let Some(home) = std::env::var_os("SUMO_HOME") {
        let home = PathBuf::from(home);
        let bin = home.join("bin").join("sumo");
        if bin.is_file() {
            return Ok(SumoInstall {
                binary: bin,
                home: Some(home),
            });
        }
        looked.push(bin.display().to_string());
    } else {
        looked.push("$SUMO_HOME (unset)".into());
    }
    for venv in venv_candidates() {
        if let Some(home) = venv_sumo_home(&venv) {
            return Ok(SumoInstall {
                binary: home.join("bin").join("sumo"),
                home: Some(home),
            });
        }
    }
    looked.push("the project .venv".into());
    if let Some(path) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&path) {
            let bin = dir.join("sumo");
            if bin.is_file() {
                return Ok(SumoInstall {
                    binary: bin,
                    home: None,
                });
            }
        }
    }
    looked.push("PATH".into());
    Err(SumoError::NotFound {
        looked: looked.join(", "),
    })
}

/// Ask the OS for a free TCP port on loopback, never one this process
/// handed out before: the port is released before sumo binds it, so two
/// threads launching at once could otherwise be given the same one (and
/// both clients connect to one sumo).
pub fn free_port() -> Result<u16, SumoError> {
    use std::collections::HashSet;
    use std::sync::{Mutex, OnceLock};
    static GIVEN: OnceLock<Mutex<HashSet<u16>>> = OnceLock::new();
    let given = GIVEN.get_or_init(|| Mutex::new(HashSet::new()));
    let mut given = given.lock().unwrap_or_else(|e| e.into_inner());
    for _ in 0..64 {
        let l = TcpListener::bind(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0))
            .map_err(SumoError::Port)?;
        let port = l.local_addr().map_err(SumoError::Port)?.port();
        if given.insert(port) {
            return Ok(port);
        }
    }
    Err(SumoError::Port(std::io::Error::new(
        std::io::ErrorKind::AddrInUse,
        "no loopback port this process has not used already",
    )))
}

/// How to start SUMO.
#[derive(Debug, Clone)]
pub struct SumoOptions {
    /// The `.sumocfg` to run.
    pub config: PathBuf,
    /// SUMO's `--seed`.
    pub seed: u64,
    /// `--step-length`, seconds.
    pub step_length_s: f64,
    /// Where SUMO's stdout and stderr go; default a file in the temp folder.
    pub log: Option<PathBuf>,
    /// More arguments, passed as they are.
    pub extra_args: Vec<String>,
    pub connect: ConnectOptions,
}

impl SumoOptions {
    pub fn new(config: impl Into<PathBuf>, seed: u64) -> Self {
        SumoOptions {
            config: config.into(),
            seed,
            step_length_s: 0.1,
            log: None,
            extra_args: Vec::new(),
            connect: ConnectOptions::default(),
        }
    }
}

/// SUMO's options for a run, after `-c <config>` (and, for TCP,
/// `--remote-port`): the step length, the seed, no step log, then
/// `extra_args`. Both backends pass exactly these.
/// What a run with an ego adds to sumo's options: physical collisions only
/// (bumpers touching, not a gap under `minGap`, SUMO's default), junctions
/// included, only warned about, so the ego's collisions are read each step
/// and the vehicles stay in the network.
pub const EGO_SUMO_ARGS: [&str; 6] = [
    "--collision.action",
    "warn",
    "--collision.check-junctions",
    "true",
    "--collision.mingap-factor",
    "0",
];

pub fn sumo_args(opts: &SumoOptions) -> Vec<std::ffi::OsString> {
    let mut out: Vec<std::ffi::OsString> = vec![
        "--step-length".into(),
        opts.step_length_s.to_string().into(),
        "--seed".into(),
        opts.seed.to_string().into(),
        "--no-step-log".into(),
        "true".into(),
    ];
    out.extend(opts.extra_args.iter().map(Into::into));
    out
}

/// A running `sumo` with its TraCI connection. Killed on drop.
#[derive(Debug)]
pub struct SumoProcess {
    child: Child,
    pub port: u16,
    pub log: PathBuf,
    pub conn: Connection,
    /// The SUMO version string from the handshake.
    pub version: String,
    follower: VehicleFollower,
}

/// The last `n` lines of a text file (empty if unreadable).
pub fn tail_lines(path: &Path, n: usize) -> String {
    let Ok(f) = File::open(path) else {
        return String::new();
    };
    let mut last: VecDeque<String> = VecDeque::with_capacity(n);
    for line in BufReader::new(f).lines().map_while(Result::ok) {
        if last.len() == n {
            last.pop_front();
        }
        last.push_back(line);
    }
    Vec::from(last).join("\n")
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => status.to_string(),
    }
}

impl SumoProcess {
    /// Start `sumo` on a free port and connect (with retries and the
    /// version handshake).
    pub fn launch(install: &SumoInstall, opts: &SumoOptions) -> Result<Self, SumoError> {
        if !opts.config.is_file() {
            return Err(SumoError::MissingConfig(opts.config.clone()));
        }
        let port = free_port()?;
        let log = opts.log.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("destine-sumo-{}-{port}.log", std::process::id()))
        });
        let out = File::create(&log).map_err(|source| SumoError::Log {
            path: log.clone(),
            source,
        })?;
        let err = out.try_clone().map_err(|source| SumoError::Log {
            path: log.clone(),
            source,
        })?;
        let mut cmd = Command::new(&install.binary);
        cmd.arg("-c")
            .arg(&opts.config)
            .arg("--remote-port")
            .arg(port.to_string())
            .args(sumo_args(opts))
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err));
        // Its own process group: a Ctrl-C at the terminal reaches destine,
        // which stops stepping and closes sumo, instead of killing sumo under it.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        if let Some(home) = &install.home {
            cmd.env("SUMO_HOME", home);
        }
        let mut child = cmd.spawn().map_err(|source| SumoError::Spawn {
            binary: install.binary.clone(),
            source,
        })?;
        let addr = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::LOCALHOST, port));
        let mut exited = None;
        let connected = Connection::connect_with(addr, &opts.connect, || match child.try_wait() {
            Ok(Some(status)) => {
                exited = Some(describe(status));
                Err(FatalError::Closed {
                    context: "sumo exited while we connected".into(),
                }
                .into())
            }
            _ => Ok(()),
        });
        let conn = match (connected, exited) {
            (Ok(conn), _) => conn,
            (Err(_), Some(status)) => {
                let _ = child.wait();
                return Err(SumoError::Exited {
                    status,
                    tail: tail_lines(&log, 10),
                    log,
                });
            }
            (Err(e), None) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(SumoError::Traci(e));
            }
        };
        let mut proc = SumoProcess {
            child,
            port,
            log,
            conn,
            version: String::new(),
            follower: VehicleFollower::new(),
        };
        match proc.conn.handshake() {
            Ok((_, version)) => proc.version = version,
            Err(e) => return Err(proc.explain(e)),
        }
        Ok(proc)
    }

    /// Advance one step and observe every vehicle (one round trip, two on
    /// steps where vehicles depart). A fatal error says whether sumo died.
    pub fn step(&mut self) -> Result<StepObservation, SumoError> {
        match self.follower.step(&mut self.conn) {
            Ok(obs) => Ok(obs),
            Err(e) => Err(self.explain(e)),
        }
    }

    /// `Some(description)` once the process has exited.
    pub fn exit_status(&mut self) -> Option<String> {
        match self.child.try_wait() {
            Ok(Some(status)) => Some(describe(status)),
            _ => None,
        }
    }

    /// Turn a fatal TraCI error into the most useful error: if sumo has
    /// exited, say so with its last lines.
    pub fn explain(&mut self, e: TraciError) -> SumoError {
        if e.is_fatal() {
            // Give a dying process a moment to be reaped.
            for _ in 0..20 {
                if let Some(status) = self.exit_status() {
                    return SumoError::Exited {
                        status,
                        log: self.log.clone(),
                        tail: tail_lines(&self.log, 10),
                    };
                }
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
        }
        SumoError::Traci(e)
    }

    /// End the simulation cleanly and wait for the process.
    pub fn close(mut self) -> Result<(), SumoError> {
        let r = self.conn.close();
        let _ = self.child.wait();
        r.map_err(SumoError::Traci)
    }

    /// The process id (for tests that kill it).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for SumoProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

impl From<FatalError> for SumoError {
    fn from(e: FatalError) -> Self {
        SumoError::Traci(TraciError::Fatal(e))
    }
}

/// The project virtualenv's Python (for SUMO's own `traci`/`sumolib` in
/// conformance tests and benchmarks), if there is one.
pub fn venv_python() -> Option<PathBuf> {
    venv_candidates()
        .into_iter()
        .map(|v| v.join("bin").join("python"))
        .find(|p| p.is_file())
}

#[cfg(test)]
mod tests {
    use super::free_port;

    #[test]
    fn free_ports_are_never_handed_out_twice() {
        let ports: Vec<u16> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..8)
                .map(|_| s.spawn(|| (0..50).map(|_| free_port().unwrap()).collect::<Vec<_>>()))
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap())
                .collect()
        });
        let distinct: std::collections::BTreeSet<u16> = ports.iter().copied().collect();
        assert_eq!(distinct.len(), ports.len());
    }
}
