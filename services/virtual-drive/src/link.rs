//! The veth pair a run puts between the EtherCAT master and the virtual drive.
//!
//! A pair carries EtherCAT frames only: no IP address on either end, IPv6 off on both (no
//! router solicitations, no duplicate-address probes), no multicast, so nothing it carries
//! can leave this machine. Its names are unique per process and call; [`VethPair`] deletes
//! the pair when dropped, also while a panic unwinds, and touches no other link.
//! Needs root (CAP_NET_ADMIN); [`require_root`] says why a caller must skip without it.

use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

/// Why a veth pair could not be made.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("creating a veth pair needs root (CAP_NET_ADMIN); running as uid {0}")]
    NotRoot(u32),
    #[error("`{command}` failed: {stderr}")]
    Command { command: String, stderr: String },
    #[error("running `ip`: {0} (is iproute2 installed?)")]
    Spawn(std::io::Error),
    #[error("{path}: {source}")]
    Sysctl {
        path: String,
        source: std::io::Error,
    },
}

/// `Ok` as root, else the reason a root-only step must be skipped.
pub fn require_root() -> Result<(), LinkError> {
    // SAFETY: geteuid has no failure mode.
    let uid = unsafe { libc::geteuid() };
    if uid == 0 {
        Ok(())
    } else {
        Err(LinkError::NotRoot(uid))
    }
}

/// Two connected virtual Ethernet interfaces: `master` for the EtherCAT master, `drive` for
/// the virtual drive. Deleted on drop.
#[derive(Debug)]
pub struct VethPair {
    master: String,
    drive: String,
}

static PAIRS: AtomicU32 = AtomicU32::new(0);

impl VethPair {
    /// Creates a pair named `fx<pid><n>m` / `fx<pid><n>d` (at most 15 bytes), up, with IPv6
    /// off, no addresses and multicast off.
    pub fn create() -> Result<Self, LinkError> {
        require_root()?;
        let n = PAIRS.fetch_add(1, Ordering::Relaxed);
        let base = format!("fx{}{}", std::process::id() % 10_000_000, n % 100);
        let pair = Self {
            master: format!("{base}m"),
            drive: format!("{base}d"),
        };
        // From here the guard exists: a failure below deletes what was made.
        ip(&[
            "link",
            "add",
            &pair.master,
            "type",
            "veth",
            "peer",
            "name",
            &pair.drive,
        ])?;
        for end in [&pair.master, &pair.drive] {
            disable_ipv6(end)?;
            ip(&["link", "set", "dev", end, "multicast", "off", "arp", "off"])?;
            ip(&["link", "set", "dev", end, "up"])?;
        }
        Ok(pair)
    }

    pub fn master(&self) -> &str {
        &self.master
    }

    pub fn drive(&self) -> &str {
        &self.drive
    }
}

impl Drop for VethPair {
    fn drop(&mut self) {
        // Deleting one end deletes both. Nothing to do if it is already gone.
        let _ = ip(&["link", "del", &self.master]);
    }
}

/// True if an interface of that name exists.
pub fn link_exists(name: &str) -> bool {
    std::path::Path::new("/sys/class/net").join(name).exists()
}

fn disable_ipv6(name: &str) -> Result<(), LinkError> {
    let path = format!("/proc/sys/net/ipv6/conf/{name}/disable_ipv6");
    if !std::path::Path::new("/proc/sys/net/ipv6").exists() {
        return Ok(()); // a kernel without IPv6 sends none
    }
    std::fs::write(&path, "1").map_err(|source| LinkError::Sysctl { path, source })
}

fn ip(args: &[&str]) -> Result<(), LinkError> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(LinkError::Spawn)?;
    if out.status.success() {
        Ok(())
    } else {
        Err(LinkError::Command {
            command: format!("ip {}", args.join(" ")),
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        })
    }
}
