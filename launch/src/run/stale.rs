//! Removal of the shared memory that killed launchers left behind.
//!
//! A launcher killed with SIGKILL cannot clean up: its children stop (parent-death signal) and
//! remove their own nodes, but the launcher's and recorder's nodes, the services they held and
//! the namespace's management segment stay in `/dev/shm` and under
//! `<temp dir>/flexaxis-<uid>/<namespace>`. At start every launcher looks at those run folders and
//! removes a namespace only when it is certainly dead: the launcher whose pid the namespace
//! name carries (`fx_<tag>_<pid>_...`) is gone AND iceoryx2 lists no live node in it. It never
//! touches a live instance, and never deletes shared-memory files by hand (iceoryx2's own
//! stale-node clean-up does).

use ipc_types::services;
use std::path::{Path, PathBuf};

/// What one clean-up pass did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct StaleCleanup {
    /// Namespaces removed.
    pub removed: Vec<String>,
    /// Namespaces left alone because their owner or a node of theirs is alive.
    pub alive: usize,
    /// Files still present in removed namespaces (should be none).
    pub files_left: Vec<PathBuf>,
}

/// The pid a namespace `fx_<tag>_<pid>_<ns>_<n>_` was created by (see
/// `ipc_types::services::new_namespace`); the tag may itself contain `_`.
pub fn owner_pid(namespace: &str) -> Option<i32> {
    let rest = namespace.strip_prefix("fx_")?.strip_suffix('_')?;
    let parts: Vec<&str> = rest.split('_').collect();
    if parts.len() < 4 {
        return None;
    }
    let n = parts.len();
    if !(parts[n - 1].chars().all(|c| c.is_ascii_digit())
        && parts[n - 2].chars().all(|c| c.is_ascii_digit()))
    {
        return None;
    }
    parts[n - 3].parse().ok()
}

/// Whether a process with this pid exists (EPERM counts as existing).
fn pid_exists(pid: i32) -> bool {
    // SAFETY: signal 0 only checks for existence.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// The run folders under `<temp dir>/flexaxis` (each named by its namespace).
fn candidates(base: &Path) -> Vec<(String, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(base) else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| e.path().is_dir())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            name.starts_with("fx_").then(|| (name, e.path()))
        })
        .collect()
}

/// Cleans one namespace if it is dead; `None` when it was left alone.
pub fn clean_if_dead(namespace: &str, root: &Path) -> Option<Vec<PathBuf>> {
    let owner = owner_pid(namespace)?;
    if owner == std::process::id() as i32 || pid_exists(owner) {
        return None;
    }
    let cfg = services::run_config(namespace, root).ok()?;
    let _ = services::cleanup_dead_nodes(&cfg);
    if !matches!(services::alive_nodes(&cfg), Ok(0)) {
        return None;
    }
    Some(services::remove_namespace(&cfg, namespace, root))
}

/// One pass over every run folder of this user ([`services::runs_base`]); an unsafe run base
/// (a symlink, another user's, not `0700`) is refused and not looked into.
pub fn remove_stale_namespaces() -> Result<StaleCleanup, services::ServiceError> {
    let base = services::runs_base()?;
    let mut out = StaleCleanup::default();
    for (namespace, root) in candidates(&base) {
        match clean_if_dead(&namespace, &root) {
            Some(left) => {
                out.files_left.extend(left);
                out.removed.push(namespace);
            }
            None => out.alive += 1,
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn owner_pid_reads_the_namespace_format() {
        let ns = services::new_namespace("run");
        assert_eq!(owner_pid(&ns), Some(std::process::id() as i32));
        let ns = services::new_namespace("with_under_scores");
        assert_eq!(owner_pid(&ns), Some(std::process::id() as i32));
        assert_eq!(owner_pid("fx_run_12_34_5_"), Some(12));
        assert_eq!(owner_pid("something_else"), None);
        assert_eq!(owner_pid("fx_run_x_34_5_"), None);
    }

    #[test]
    fn a_live_namespace_is_never_touched() {
        let guard = services::NamespaceGuard::new("stale_live").unwrap();
        let node = services::create_node(guard.config(), "alive").unwrap();
        let _svc = services::sensor_service(&node).unwrap();
        // Owned by this (live) process.
        assert_eq!(clean_if_dead(guard.namespace(), guard.root()), None);
        let pass = remove_stale_namespaces().unwrap();
        assert!(!pass.removed.iter().any(|n| n == guard.namespace()));
        assert!(!guard.leftover_files().is_empty(), "still in use");
        drop(_svc);
        drop(node);
        let ns = guard.namespace().to_string();
        drop(guard);
        assert!(services::leftover_files(&ns).unwrap().is_empty());
    }
}
