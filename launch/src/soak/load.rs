//! The soak's background load: one `stress-ng` started for the whole soak, in its own process
//! group, killed (group SIGTERM, then SIGKILL) and reaped when dropped, which covers the end,
//! errors and Ctrl-C alike; `PR_SET_PDEATHSIG` covers a launcher that is killed outright.
//!
//! There is no built-in substitute: without stress-ng a `--load` soak is refused, because a home-made
//! load would not be the same load from one machine to the next. This module must not measure.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Kind of background load (`--load`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LoadKind {
    /// Two CPU hogs (`--cpu 2`).
    Cpu,
    /// One worker cycling through 256 MiB (`--vm 1 --vm-bytes 256M`).
    Memory,
    /// sync() and 64 MiB file writes (`--io 1 --hdd 1 --hdd-bytes 64M`).
    Io,
}

impl LoadKind {
    pub fn name(self) -> &'static str {
        match self {
            LoadKind::Cpu => "cpu",
            LoadKind::Memory => "memory",
            LoadKind::Io => "io",
        }
    }

    /// stress-ng's arguments for this load; `temp` holds the io load's files.
    pub fn stress_ng_args(self, temp: &Path) -> Vec<String> {
        let a: &[&str] = match self {
            LoadKind::Cpu => &["--cpu", "2"],
            LoadKind::Memory => &["--vm", "1", "--vm-bytes", "256M"],
            LoadKind::Io => &["--io", "1", "--hdd", "1", "--hdd-bytes", "64M"],
        };
        let mut v: Vec<String> = a.iter().map(|s| s.to_string()).collect();
        if self == LoadKind::Io {
            v.push("--temp-path".into());
            v.push(temp.display().to_string());
        }
        v
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("--load {kind} needs stress-ng, which is not installed (not found on PATH); install it with `apt-get install -y stress-ng`, or run the soak without --load")]
    Missing { kind: &'static str },
    #[error("starting stress-ng for --load {kind}: {source}")]
    Start {
        kind: &'static str,
        source: std::io::Error,
    },
    #[error("stress-ng for --load {kind} exited at once ({status}); see {log}")]
    ExitedAtOnce {
        kind: &'static str,
        status: String,
        log: String,
    },
}

/// A running stress-ng; dropping it stops and reaps it.
pub struct BackgroundLoad {
    pub kind: LoadKind,
    /// The command line, for the report.
    pub command: String,
    child: Child,
    exited: Option<std::process::ExitStatus>,
}

/// `stress-ng` on PATH, if any.
pub fn find_stress_ng() -> Option<PathBuf> {
    let paths = std::env::var_os("PATH")?;
    std::env::split_paths(&paths)
        .map(|d| d.join("stress-ng"))
        .find(|p| p.is_file())
}

impl BackgroundLoad {
    /// Starts the load; its output goes to `log`. Waits half a second to catch a stress-ng that
    /// refuses its options.
    pub fn start(kind: LoadKind, log: &Path, temp: &Path) -> Result<Self, LoadError> {
        let program = find_stress_ng().ok_or(LoadError::Missing { kind: kind.name() })?;
        let args = kind.stress_ng_args(temp);
        let start = |source| LoadError::Start {
            kind: kind.name(),
            source,
        };
        let out = std::fs::File::create(log).map_err(start)?;
        let err = out.try_clone().map_err(start)?;
        let mut cmd = Command::new(&program);
        cmd.args(&args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            // Its own group: a terminal Ctrl-C reaches the soak, which stops the load itself,
            // and the whole group (stress-ng forks its workers) is signalled at once.
            .process_group(0);
        // SAFETY: prctl is async-signal-safe; the closure touches no memory of the parent.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong);
                Ok(())
            });
        }
        let child = cmd.spawn().map_err(start)?;
        let mut load = Self {
            kind,
            command: format!("{} {}", program.display(), args.join(" ")),
            child,
            exited: None,
        };
        std::thread::sleep(Duration::from_millis(500));
        if let Some(status) = load.poll() {
            return Err(LoadError::ExitedAtOnce {
                kind: kind.name(),
                status: status.to_string(),
                log: log.display().to_string(),
            });
        }
        Ok(load)
    }

    /// Its exit status if it has ended (reaped).
    pub fn poll(&mut self) -> Option<std::process::ExitStatus> {
        if self.exited.is_none() {
            if let Ok(Some(s)) = self.child.try_wait() {
                self.exited = Some(s);
            }
        }
        self.exited
    }

    /// SIGTERM to its process group, up to 5 s for stress-ng to stop and reap its workers,
    /// then SIGKILL to the group; reaps the leader.
    pub fn stop(&mut self) {
        if self.poll().is_some() {
            return;
        }
        let pgid = self.child.id() as libc::pid_t;
        // SAFETY: the group was created for our own child, not yet reaped, so its id cannot
        // have been reused.
        unsafe {
            libc::kill(-pgid, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.poll().is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        if self.exited.is_none() {
            // SAFETY: as above, the leader is still not reaped.
            unsafe {
                libc::kill(-pgid, libc::SIGKILL);
            }
            self.exited = self.child.wait().ok();
        }
    }
}

impl Drop for BackgroundLoad {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stress_ng_arguments_per_kind() {
        let t = Path::new("/tmp/x");
        assert_eq!(LoadKind::Cpu.stress_ng_args(t), ["--cpu", "2"]);
        assert_eq!(
            LoadKind::Memory.stress_ng_args(t),
            ["--vm", "1", "--vm-bytes", "256M"]
        );
        assert_eq!(
            LoadKind::Io.stress_ng_args(t).join(" "),
            "--io 1 --hdd 1 --hdd-bytes 64M --temp-path /tmp/x"
        );
    }
}
