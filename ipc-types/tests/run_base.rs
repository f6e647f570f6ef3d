//! The per-user run base is used only when it is this user's private folder (not a symlink,
//! owned by the user, mode `0700`), and narrowing the mode of a run's files never follows a
//! symlink. Every test works in its own temporary folder (named with the pid and a counter,
//! removed on every path by [`Scratch`]) and never touches the real run base.

use ipc_types::services::{self, FileKind, PathRefusal, ServiceError};
use std::io::Write as _;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

/// A fresh temporary folder, removed (with everything in it) when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("fx-run-base-test-{}-{n}-{tag}", std::process::id()));
        std::fs::create_dir(&dir).unwrap();
        Self(dir)
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The run base [`services::runs_base_in`] uses under `temp`.
fn base_in(temp: &Path) -> PathBuf {
    // SAFETY: getuid has no preconditions.
    temp.join(format!("flexaxis-{}", unsafe { libc::getuid() }))
}

fn mode_of(p: &Path) -> u32 {
    std::fs::symlink_metadata(p).unwrap().mode() & 0o7777
}

fn mkdir_mode(p: &Path, mode: u32) {
    std::fs::create_dir(p).unwrap();
    std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode)).unwrap();
}

#[test]
fn a_missing_run_base_is_created_0700_and_then_accepted() {
    let tmp = Scratch::new("missing");
    let base = services::runs_base_in(tmp.path()).unwrap();
    assert_eq!(base, base_in(tmp.path()));
    assert!(std::fs::symlink_metadata(&base).unwrap().is_dir());
    assert_eq!(mode_of(&base), 0o700);
    // SAFETY: geteuid has no preconditions.
    assert_eq!(std::fs::metadata(&base).unwrap().uid(), unsafe {
        libc::geteuid()
    });
    services::check_run_base(&base).unwrap();
    assert_eq!(services::runs_base_in(tmp.path()).unwrap(), base);
}

#[test]
fn a_symlinked_run_base_is_refused_and_its_target_untouched() {
    let tmp = Scratch::new("symlink");
    let target = tmp.path().join("target");
    mkdir_mode(&target, 0o755);
    let base = base_in(tmp.path());
    std::os::unix::fs::symlink(&target, &base).unwrap();
    let err = services::runs_base_in(tmp.path()).unwrap_err();
    assert!(
        matches!(&err, ServiceError::RunBase { path, reason: PathRefusal::Symlink } if *path == base),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.contains(&*base.to_string_lossy()), "{msg}");
    assert!(msg.contains("is a symlink"), "{msg}");
    // A symlink to a private folder of ours is refused too.
    std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o700)).unwrap();
    assert!(matches!(
        services::check_run_base(&base),
        Err(ServiceError::RunBase {
            reason: PathRefusal::Symlink,
            ..
        })
    ));
    std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o755)).unwrap();
    assert!(services::check_run_base(&base).is_err());
    assert_eq!(mode_of(&target), 0o755, "the target's mode is unchanged");
    assert!(std::fs::symlink_metadata(&base)
        .unwrap()
        .file_type()
        .is_symlink());
}

#[test]
fn a_foreign_owned_run_base_is_refused() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        let _ = writeln!(
            std::io::stderr(),
            "skipped: not root (cannot give a folder to another user)"
        );
        return;
    }
    const NOBODY: u32 = 65534;
    let tmp = Scratch::new("foreign");
    let base = base_in(tmp.path());
    mkdir_mode(&base, 0o700);
    std::os::unix::fs::chown(&base, Some(NOBODY), Some(NOBODY)).unwrap();
    let err = services::runs_base_in(tmp.path()).unwrap_err();
    assert!(
        matches!(
            &err,
            ServiceError::RunBase {
                reason: PathRefusal::Owner {
                    uid: NOBODY,
                    expected: 0
                },
                ..
            }
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.contains(&*base.to_string_lossy()), "{msg}");
    assert!(msg.contains("owned by uid 65534, not 0"), "{msg}");
    let meta = std::fs::symlink_metadata(&base).unwrap();
    assert_eq!(meta.uid(), NOBODY, "not taken over");
    assert_eq!(meta.mode() & 0o7777, 0o700);
}

#[test]
fn a_run_base_of_mode_0755_is_refused() {
    let tmp = Scratch::new("mode");
    let base = base_in(tmp.path());
    mkdir_mode(&base, 0o755);
    let err = services::runs_base_in(tmp.path()).unwrap_err();
    assert!(
        matches!(
            &err,
            ServiceError::RunBase {
                reason: PathRefusal::Mode {
                    mode: 0o755,
                    required: 0o700
                },
                ..
            }
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.contains(&*base.to_string_lossy()), "{msg}");
    assert!(msg.contains("mode 0755, must be 0700"), "{msg}");
    assert_eq!(mode_of(&base), 0o755, "not repaired");
    // Narrower is refused as well: exactly 0700.
    std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o500)).unwrap();
    assert!(matches!(
        services::check_run_base(&base),
        Err(ServiceError::RunBase {
            reason: PathRefusal::Mode { mode: 0o500, .. },
            ..
        })
    ));
    std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o700)).unwrap();
    services::check_run_base(&base).unwrap();
}

#[test]
fn a_run_base_that_is_a_file_is_refused() {
    let tmp = Scratch::new("file");
    let base = base_in(tmp.path());
    std::fs::write(&base, b"").unwrap();
    std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o700)).unwrap();
    assert!(matches!(
        services::check_run_base(&base),
        Err(ServiceError::RunBase {
            reason: PathRefusal::NotDirectory,
            ..
        })
    ));
}

#[test]
fn narrowing_a_symlinked_segment_does_not_follow_it() {
    let tmp = Scratch::new("segment");
    let shm = tmp.path().join("shm");
    mkdir_mode(&shm, 0o700);
    let victim = tmp.path().join("victim");
    std::fs::write(&victim, b"not a segment").unwrap();
    std::fs::set_permissions(&victim, std::fs::Permissions::from_mode(0o644)).unwrap();
    let prefix = "fx_test_ns_";
    let segment = shm.join(format!("{prefix}node.global_mgmt"));
    std::fs::write(&segment, b"").unwrap();
    std::fs::set_permissions(&segment, std::fs::Permissions::from_mode(0o666)).unwrap();
    let link = shm.join(format!("{prefix}planted.data"));
    std::os::unix::fs::symlink(&victim, &link).unwrap();
    let other = shm.join("fx_other_ns_x.data");
    std::fs::write(&other, b"").unwrap();
    std::fs::set_permissions(&other, std::fs::Permissions::from_mode(0o666)).unwrap();

    // Directly: refused, neither the link nor its target changes.
    let err = services::chmod_nofollow(&link, FileKind::File, |m| m & 0o700).unwrap_err();
    assert!(
        matches!(&err, ServiceError::Refused { path, reason: PathRefusal::Symlink } if *path == link),
        "{err:?}"
    );
    assert!(err.to_string().contains("is a symlink"), "{err}");
    assert_eq!(mode_of(&victim), 0o644);

    // The namespace's pass: the real segment is narrowed, the symlink refused and reported.
    let err = services::restrict_segments_in(&shm, prefix).unwrap_err();
    assert!(
        matches!(&err, ServiceError::Refused { path, reason: PathRefusal::Symlink } if *path == link),
        "{err:?}"
    );
    assert_eq!(mode_of(&segment), 0o600, "the real segment is narrowed");
    assert_eq!(mode_of(&victim), 0o644, "the symlink's target is unchanged");
    assert_eq!(mode_of(&other), 0o666, "another namespace is not touched");

    std::fs::remove_file(&link).unwrap();
    assert_eq!(services::restrict_segments_in(&shm, prefix).unwrap(), 0);
}

#[test]
fn a_symlinked_run_folder_is_refused_by_create_node() {
    let tmp = Scratch::new("root");
    let target = tmp.path().join("target");
    mkdir_mode(&target, 0o755);
    let root = tmp.path().join("run");
    std::os::unix::fs::symlink(&target, &root).unwrap();
    let namespace = services::new_namespace("symroot");
    let cfg = services::run_config(&namespace, &root).unwrap();
    let err = services::create_node(&cfg, "io").unwrap_err();
    assert!(
        matches!(&err, ServiceError::Refused { path, reason: PathRefusal::Symlink } if *path == root),
        "{err:?}"
    );
    assert_eq!(mode_of(&target), 0o755, "the target's mode is unchanged");
    assert!(services::leftover_files_in(&namespace, &target).is_empty());
}

#[test]
fn private_dirs_are_created_0700_and_existing_ones_left_alone() {
    let tmp = Scratch::new("private");
    let nested = tmp.path().join("runs").join("run-1");
    assert!(services::create_private_dir(&nested).unwrap());
    assert_eq!(mode_of(&tmp.path().join("runs")), 0o700);
    assert_eq!(mode_of(&nested), 0o700);
    assert!(!services::create_private_dir(&nested).unwrap());

    let users = tmp.path().join("users_out");
    mkdir_mode(&users, 0o755);
    assert!(!services::create_private_dir(&users).unwrap());
    assert_eq!(mode_of(&users), 0o755, "an existing folder is the user's");
    assert!(services::create_private_dir(&users.join("sub")).unwrap());
    assert_eq!(mode_of(&users), 0o755);
    assert_eq!(mode_of(&users.join("sub")), 0o700);

    let dangling = tmp.path().join("dangling");
    std::os::unix::fs::symlink(tmp.path().join("nowhere"), &dangling).unwrap();
    assert!(matches!(
        services::create_private_dir(&dangling),
        Err(ServiceError::Refused {
            reason: PathRefusal::Symlink,
            ..
        })
    ));
    assert!(!tmp.path().join("nowhere").exists());

    let file = tmp.path().join("a_file");
    std::fs::write(&file, b"").unwrap();
    assert!(matches!(
        services::create_private_dir(&file),
        Err(ServiceError::Refused {
            reason: PathRefusal::NotDirectory,
            ..
        })
    ));
}
