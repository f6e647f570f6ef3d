//! A run's shared memory and run folder are its user's only: every segment and description
//! file of a namespace carries no group or other permission bit, the run folder is `0700`, and
//! (when the test runs as root and can become another user) a process of another user can
//! neither open any of them nor create a file in the run folder.

use ipc_types::services::{self, NamespaceGuard};
use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;

/// Opens every service of a run from two nodes, with a publisher and a subscriber on the
/// sensor and drive-command channels, so every kind of segment exists.
fn with_a_live_run(tag: &str, check: impl FnOnce(&NamespaceGuard)) {
    let ns = NamespaceGuard::new(tag).unwrap();
    {
        let io = services::create_node(ns.config(), "io").unwrap();
        let ctl = services::create_node(ns.config(), "controller").unwrap();
        let sensor = services::sensor_service(&io).unwrap();
        let sensor_c = services::sensor_service(&ctl).unwrap();
        let cmd = services::drive_command_service(&ctl).unwrap();
        let cmd_io = services::drive_command_service(&io).unwrap();
        let _p1 = services::publisher(&sensor).unwrap();
        let _s1 = services::subscriber(&sensor_c).unwrap();
        let _p2 = services::publisher(&cmd).unwrap();
        let _s2 = services::subscriber(&cmd_io).unwrap();
        let _ = services::plan_service(&ctl).unwrap();
        let _ = services::telemetry_service(&ctl).unwrap();
        let _ = services::events_service(&ctl).unwrap();
        let _ = services::control_request_service(&ctl).unwrap();
        let _ = services::control_reply_service(&ctl).unwrap();
        let _ = services::supervisor_command_service(&ctl).unwrap();
        let _ = services::supervisor_reply_service(&ctl).unwrap();
        check(&ns);
    }
    let left = services::remove_namespace(ns.config(), ns.namespace(), ns.root());
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn every_file_of_a_run_is_owner_only() {
    with_a_live_run("perm_mode", |ns| {
        let files = ns.leftover_files();
        let shm: Vec<_> = files
            .iter()
            .filter(|p| p.starts_with(services::SHM_DIR))
            .collect();
        for suffix in ["global_mgmt", ".data", ".dynamic", ".connection"] {
            assert!(
                shm.iter().any(|p| p.to_string_lossy().ends_with(suffix)),
                "a `{suffix}` segment exists: {shm:?}"
            );
        }
        assert!(
            files.len() > shm.len(),
            "description files exist under the run folder"
        );
        let open = services::files_open_to_others(ns.namespace(), ns.root());
        assert!(open.is_empty(), "open to other users: {open:?}");
    });
}

#[test]
fn another_user_can_open_nothing_of_a_run() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: cannot become another user; the mode test covers the permissions");
        return;
    }
    with_a_live_run("perm_user", |ns| {
        let files: Vec<CString> = ns
            .leftover_files()
            .iter()
            .map(|p| CString::new(p.as_os_str().as_bytes()).unwrap())
            .collect();
        assert!(!files.is_empty());
        let intruder_file =
            CString::new(ns.root().join("intruder").as_os_str().as_bytes()).unwrap();
        // Everything the child touches is prepared before the fork: after it, the child only
        // makes system calls (no allocation in a copy of a multi-threaded process).
        // SAFETY: the child calls only async-signal-safe functions, then _exit.
        let pid = unsafe { libc::fork() };
        assert!(pid >= 0, "fork");
        if pid == 0 {
            unsafe {
                const NOBODY: libc::uid_t = 65534;
                if libc::setgroups(0, std::ptr::null()) != 0
                    || libc::setgid(NOBODY) != 0
                    || libc::setuid(NOBODY) != 0
                {
                    libc::_exit(100);
                }
                let mut opened = 0;
                for f in &files {
                    for flags in [libc::O_RDONLY, libc::O_RDWR] {
                        let fd = libc::open(f.as_ptr(), flags);
                        if fd >= 0 {
                            opened += 1;
                            libc::close(fd);
                        }
                    }
                }
                let fd = libc::open(
                    intruder_file.as_ptr(),
                    libc::O_CREAT | libc::O_WRONLY,
                    0o600,
                );
                if fd >= 0 {
                    opened += 1;
                }
                libc::_exit(opened.min(99));
            }
        }
        let mut status = 0;
        // SAFETY: pid is our child.
        unsafe { libc::waitpid(pid, &mut status, 0) };
        assert!(libc::WIFEXITED(status), "child status {status}");
        let code = libc::WEXITSTATUS(status);
        assert_ne!(code, 100, "the child could not become nobody");
        assert_eq!(
            code,
            0,
            "another user opened {code} of {} files (or created one in the run folder)",
            files.len()
        );
    });
}
