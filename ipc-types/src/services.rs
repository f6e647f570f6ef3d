//! The iceoryx2 services of the runtime: names, fixed settings, isolation per run, clean-up.
//!
//! Every process opens a service through the one function here that fixes its settings
//! (settings given when opening are only minimums, so a process opening with its own numbers
//! could create a service the others then fail to open), and every node is created from the
//! explicit [`run_config`] of its run: never from `Config::global_config()`, which silently
//! loads `config/iceoryx2.toml`, `~/.config/iceoryx2/` or `/etc/iceoryx2/` files.
//!
//! Overflow policy. Services whose publisher is the 1 kHz controller or the I/O loop (sensor
//! frames, drive commands, telemetry, events, control replies) have safe overflow ON: a full
//! subscriber buffer loses its oldest sample and the real-time publisher never blocks; a
//! receiver sees losses as gaps in `seq` ([`crate::messages::SeqGate::gaps`]). Services whose
//! publisher is not real-time and whose messages must not be lost (plan chunks, control
//! requests, supervisor commands and replies) have safe overflow OFF, and their publishers made
//! by [`publisher`] never block either: a full subscriber buffer makes `send` return
//! `Err(SendError::UnableToDeliver)` (the sample still goes to every other subscriber) and the
//! sender retries later or gives up (iceoryx2's default strategy for a non-overflowing service
//! would instead spin until the subscriber makes room).
//!
//! This module must not contain the processes' loops nor any control logic.

use crate::messages::{
    AxisEvent, ControlReply, ControlRequest, MachineCommand, MachineFrame, MoveDone, PlanChunk,
    SupervisorCommand, SupervisorReply, Telemetry,
};
use iceoryx2::config::Config;
use iceoryx2::node::{NodeCreationFailure, NodeListFailure};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::{
    ipc, CallbackProgression, FileName, Node, NodeBuilder, NodeName, NodeState, PortFactory as _,
    SemanticString, ServiceName, SignalHandlingMode, ZeroCopySend,
};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The node type of every flexaxis process.
pub type IpcNode = Node<ipc::Service>;
/// A publish-subscribe service handle (port factory) for payload `T`.
pub type Service<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
/// A publisher of `T`.
pub type Pub<T> = Publisher<ipc::Service, T, ()>;
/// A subscriber of `T`.
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;

/// Where shared memory lives on Linux; iceoryx2 names its segments `<prefix><hash>.<suffix>`.
pub const SHM_DIR: &str = "/dev/shm";

/// The fixed settings of one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSpec {
    /// Service name.
    pub name: &'static str,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Processes that may open the service at the same time.
    pub max_nodes: usize,
    /// Samples a late subscriber receives on connecting.
    pub history_size: usize,
    /// Samples a subscriber buffers before overflow (or backpressure).
    pub subscriber_max_buffer_size: usize,
    /// ON: the oldest buffered sample is overwritten; OFF: see [`publisher`].
    pub safe_overflow: bool,
}

/// Nodes per service: launcher/recorder, I/O, controller, trajectory, plus spares for tools
/// and restarts while a dead node awaits clean-up.
const MAX_NODES: usize = 8;

/// Sensor frames, I/O -> controller: latest value wins.
pub const SENSOR: ServiceSpec = ServiceSpec {
    name: "flexaxis/io_to_controller/sensor",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 2,
    safe_overflow: true,
};

/// Drive commands, controller -> I/O: one publisher only, so a second controller is refused.
pub const DRIVE_COMMAND: ServiceSpec = ServiceSpec {
    name: "flexaxis/controller_to_io/drive_command",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 2,
    safe_overflow: true,
};

/// Plan chunks, trajectory -> controller: a whole 16384-sample plan (256 chunks) in flight.
pub const PLAN: ServiceSpec = ServiceSpec {
    name: "flexaxis/trajectory_to_controller/plan",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 256,
    safe_overflow: false,
};

/// Control requests, trajectory -> controller.
pub const CONTROL_REQUEST: ServiceSpec = ServiceSpec {
    name: "flexaxis/trajectory_to_controller/request",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 16,
    safe_overflow: false,
};

/// Control replies, controller -> trajectory (controller publishes: overflow ON).
pub const CONTROL_REPLY: ServiceSpec = ServiceSpec {
    name: "flexaxis/controller_to_trajectory/reply",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 16,
    safe_overflow: true,
};

/// Telemetry, controller -> recorder/supervisor: about 2 s at 1 kHz of slack for the recorder.
pub const TELEMETRY: ServiceSpec = ServiceSpec {
    name: "flexaxis/controller/telemetry",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 2048,
    safe_overflow: true,
};

/// Axis events, controller -> recorder.
pub const EVENTS: ServiceSpec = ServiceSpec {
    name: "flexaxis/controller/events",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 256,
    safe_overflow: true,
};

/// Supervisor commands, launcher -> trajectory.
pub const SUPERVISOR_COMMAND: ServiceSpec = ServiceSpec {
    name: "flexaxis/supervisor/command",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 16,
    safe_overflow: false,
};

/// Supervisor replies, trajectory -> launcher.
pub const SUPERVISOR_REPLY: ServiceSpec = ServiceSpec {
    name: "flexaxis/supervisor/reply",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 16,
    safe_overflow: false,
};

/// Finished moves, trajectory -> bridge (and tools): not real-time, newest kept.
pub const MOVES: ServiceSpec = ServiceSpec {
    name: "flexaxis/trajectory/moves",
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 64,
    safe_overflow: true,
};

/// Remote supervision commands, Zenoh bridge -> launcher, which passes them on to the
/// trajectory supervisor as its own (never straight to the controller).
pub const BRIDGE_COMMAND: ServiceSpec = ServiceSpec {
    name: "flexaxis/bridge/command",
    max_publishers: 1,
    max_subscribers: 2,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 16,
    safe_overflow: false,
};

/// The answers to them, launcher -> Zenoh bridge (`request_id` = the bridge's).
pub const BRIDGE_REPLY: ServiceSpec = ServiceSpec {
    name: "flexaxis/bridge/reply",
    max_publishers: 1,
    max_subscribers: 2,
    max_nodes: MAX_NODES,
    history_size: 0,
    subscriber_max_buffer_size: 16,
    safe_overflow: false,
};

/// Every service, for listings and tests.
pub const ALL: [ServiceSpec; 12] = [
    SENSOR,
    DRIVE_COMMAND,
    PLAN,
    CONTROL_REQUEST,
    CONTROL_REPLY,
    TELEMETRY,
    EVENTS,
    SUPERVISOR_COMMAND,
    SUPERVISOR_REPLY,
    MOVES,
    BRIDGE_COMMAND,
    BRIDGE_REPLY,
];

/// Failures of setting up the runtime's iceoryx2 resources, naming what failed.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("namespace {namespace:?} is not a valid file-name prefix")]
    InvalidNamespace { namespace: String },
    #[error("root path {path:?} is not an absolute, valid iceoryx2 path")]
    InvalidRoot { path: PathBuf },
    #[error("{name:?} is not a valid iceoryx2 name")]
    InvalidName { name: String },
    #[error("cannot create node {name:?}: {source:?}")]
    Node {
        name: String,
        source: NodeCreationFailure,
    },
    #[error("cannot open or create service {service}: {source:?}")]
    Open {
        service: &'static str,
        source: PublishSubscribeOpenOrCreateError,
    },
    #[error("cannot create a publisher on {service}: {source:?}")]
    Publisher {
        service: String,
        source: PublisherCreateError,
    },
    #[error("cannot create a subscriber on {service}: {source:?}")]
    Subscriber {
        service: String,
        source: SubscriberCreateError,
    },
    #[error("cannot list the nodes: {source:?}")]
    List { source: NodeListFailure },
    #[error("cannot create the run folder {path} (owner-only): {source}")]
    RunFolder {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The per-user run base ([`runs_base`]) is not this user's private folder: it is never
    /// used, nor repaired.
    #[error("refusing the run base {path}: {reason}")]
    RunBase { path: PathBuf, reason: PathRefusal },
    /// A file or folder of a run whose permissions were to be narrowed (or a run folder to be
    /// used) is not what it must be; its mode (and its target's, for a symlink) is unchanged.
    #[error("refusing {path}: {reason}")]
    Refused { path: PathBuf, reason: PathRefusal },
}

/// Why a path of a run was refused (the text completes "refusing PATH: ...").
#[derive(Debug, thiserror::Error)]
pub enum PathRefusal {
    #[error("is a symlink")]
    Symlink,
    #[error("is not a directory")]
    NotDirectory,
    #[error("is not a regular file")]
    NotRegularFile,
    #[error("is owned by uid {uid}, not {expected}")]
    Owner { uid: u32, expected: u32 },
    #[error("has mode {mode:04o}, must be {required:04o}")]
    Mode { mode: u32, required: u32 },
    #[error("cannot be opened or inspected: {0}")]
    Io(std::io::Error),
}

/// What a path of a run must be before its mode is changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    File,
    Directory,
}

/// The configuration of one run: iceoryx2 defaults (no config file is read) with every file
/// name prefixed by `namespace` and every non-shared-memory file under `root`.
pub fn run_config(namespace: &str, root: &Path) -> Result<Config, ServiceError> {
    let prefix =
        FileName::new(namespace.as_bytes()).map_err(|_| ServiceError::InvalidNamespace {
            namespace: namespace.to_string(),
        })?;
    let root_str = root.to_str().filter(|_| root.is_absolute());
    let root_path = root_str
        .and_then(|s| iceoryx2::prelude::Path::new(s.as_bytes()).ok())
        .ok_or_else(|| ServiceError::InvalidRoot {
            path: root.to_path_buf(),
        })?;
    let mut cfg = Config::default();
    cfg.global.prefix = prefix;
    cfg.global.set_root_path(&root_path);
    Ok(cfg)
}

/// A namespace unique on this machine for this run: `fx_<tag>_<pid>_<monotonic ns>_<n>_`.
/// `tag` keeps only ASCII alphanumerics and `_`, at most 24 characters.
pub fn new_namespace(tag: &str) -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let tag: String = tag
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '_')
        .take(24)
        .collect();
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    format!("fx_{tag}_{}_{}_{n}_", std::process::id(), monotonic_ns())
}

/// The mode of the run base and of every folder the runtime creates for a run.
pub const PRIVATE_DIR_MODE: u32 = 0o700;

/// The folder of this user's run folders, `<temp dir>/flexaxis-<uid>`, checked (and created if
/// missing) by [`check_run_base`]: one per user, owned by the user, mode `0700`, not a symlink.
pub fn runs_base() -> Result<PathBuf, ServiceError> {
    runs_base_in(&std::env::temp_dir())
}

/// [`runs_base`] under the temporary folder `temp`: `<temp>/flexaxis-<uid>`, checked.
pub fn runs_base_in(temp: &Path) -> Result<PathBuf, ServiceError> {
    let base = runs_base_path_in(temp);
    check_run_base(&base)?;
    Ok(base)
}

/// The path of the run base under `temp`, unchecked.
fn runs_base_path_in(temp: &Path) -> PathBuf {
    // SAFETY: getuid has no preconditions and cannot fail.
    let uid = unsafe { libc::getuid() };
    temp.join(format!("flexaxis-{uid}"))
}

/// Checks that `base` is a private folder of this user before any run uses it: not a symlink
/// (looked at with lstat), a directory, owned by the effective user and of mode exactly `0700`.
/// A missing `base` is created `0700` (its parent must exist) and checked again; one created
/// concurrently by another process is checked like any existing one. Anything else is refused
/// with [`ServiceError::RunBase`] and left as it is: a foreign-owned, symlinked or widened base
/// is not repaired (another user may have planted it).
pub fn check_run_base(base: &Path) -> Result<(), ServiceError> {
    use std::os::unix::fs::DirBuilderExt;
    let refuse = |reason| ServiceError::RunBase {
        path: base.to_path_buf(),
        reason,
    };
    match std::fs::symlink_metadata(base) {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            match std::fs::DirBuilder::new()
                .mode(PRIVATE_DIR_MODE)
                .create(base)
            {
                // Exactly 0700 whatever the umask; never through a symlink.
                Ok(()) => {
                    set_mode_nofollow(base, FileKind::Directory, |_| PRIVATE_DIR_MODE)
                        .map_err(refuse)?;
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(refuse(PathRefusal::Io(e))),
            }
        }
        Err(e) => return Err(refuse(PathRefusal::Io(e))),
    }
    let meta = std::fs::symlink_metadata(base).map_err(|e| refuse(PathRefusal::Io(e)))?;
    check_private_dir_meta(&meta).map_err(refuse)
}

/// A file or folder that is ours (the effective uid's).
fn check_owner(meta: &std::fs::Metadata) -> Result<(), PathRefusal> {
    use std::os::unix::fs::MetadataExt;
    let expected = euid();
    if meta.uid() != expected {
        return Err(PathRefusal::Owner {
            uid: meta.uid(),
            expected,
        });
    }
    Ok(())
}

fn check_private_dir_meta(meta: &std::fs::Metadata) -> Result<(), PathRefusal> {
    use std::os::unix::fs::MetadataExt;
    if meta.file_type().is_symlink() {
        return Err(PathRefusal::Symlink);
    }
    if !meta.is_dir() {
        return Err(PathRefusal::NotDirectory);
    }
    check_owner(meta)?;
    let mode = meta.mode() & 0o7777;
    if mode != PRIVATE_DIR_MODE {
        return Err(PathRefusal::Mode {
            mode,
            required: PRIVATE_DIR_MODE,
        });
    }
    Ok(())
}

fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The run folder a namespace uses by default: `<runs_base>/<namespace>`, after checking the
/// run base.
pub fn default_run_root(namespace: &str) -> Result<PathBuf, ServiceError> {
    Ok(runs_base()?.join(namespace))
}

/// Creates the folder `dir` of a run and its missing parents, each `0700` (exactly, whatever
/// the umask) and owned by this user; returns whether `dir` was created. A `dir` that exists
/// already (a folder given with `--out`, even through a symlink) is the user's and is left as
/// it is, and so is every existing parent; a `dir` that exists but is not a directory is
/// refused. The one place the runtime creates run folders: launcher output folders, the
/// processes' run folders, iceoryx2's run root.
pub fn create_private_dir(dir: &Path) -> Result<bool, ServiceError> {
    use std::os::unix::fs::DirBuilderExt;
    let exists = |dir: &Path| -> Result<bool, ServiceError> {
        match std::fs::metadata(dir) {
            Ok(m) if m.is_dir() => Ok(true),
            Ok(_) => Err(ServiceError::Refused {
                path: dir.to_path_buf(),
                reason: PathRefusal::NotDirectory,
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
            Err(source) => Err(ServiceError::RunFolder {
                path: dir.to_path_buf(),
                source,
            }),
        }
    };
    if exists(dir)? {
        return Ok(false);
    }
    if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        create_private_dir(parent)?;
    }
    match std::fs::DirBuilder::new()
        .mode(PRIVATE_DIR_MODE)
        .create(dir)
    {
        Ok(()) => {
            set_mode_nofollow(dir, FileKind::Directory, |_| PRIVATE_DIR_MODE).map_err(
                |reason| ServiceError::Refused {
                    path: dir.to_path_buf(),
                    reason,
                },
            )?;
            Ok(true)
        }
        // Created concurrently (someone else's, checked like an existing folder), or a
        // dangling symlink (refused).
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            if exists(dir)? {
                Ok(false)
            } else {
                Err(ServiceError::Refused {
                    path: dir.to_path_buf(),
                    reason: PathRefusal::Symlink,
                })
            }
        }
        Err(source) => Err(ServiceError::RunFolder {
            path: dir.to_path_buf(),
            source,
        }),
    }
}

/// Changes the permission bits of `path` to `new_mode(current bits)` without ever following a
/// symlink: `path` is opened with `O_NOFOLLOW | O_CLOEXEC` (read-only and non-blocking for a
/// file, `O_DIRECTORY` for a folder), the open descriptor is checked with `fstat` to be of
/// `kind` and owned by this user, and only then changed with `fchmod`. A symlink (or anything
/// else) at `path` is refused and neither it nor its target changes. Returns the bits set.
pub fn chmod_nofollow(
    path: &Path,
    kind: FileKind,
    new_mode: impl FnOnce(u32) -> u32,
) -> Result<u32, ServiceError> {
    set_mode_nofollow(path, kind, new_mode).map_err(|reason| ServiceError::Refused {
        path: path.to_path_buf(),
        reason,
    })
}

fn set_mode_nofollow(
    path: &Path,
    kind: FileKind,
    new_mode: impl FnOnce(u32) -> u32,
) -> Result<u32, PathRefusal> {
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
    let flags = libc::O_NOFOLLOW
        | libc::O_CLOEXEC
        | match kind {
            FileKind::File => libc::O_NONBLOCK | libc::O_NOCTTY,
            FileKind::Directory => libc::O_DIRECTORY,
        };
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(flags)
        .open(path)
        .map_err(|e| match e.raw_os_error() {
            // O_NOFOLLOW: ELOOP for a symlink, or ENOTDIR when O_DIRECTORY is checked first.
            Some(libc::ELOOP | libc::ENOTDIR)
                if std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink()) =>
            {
                PathRefusal::Symlink
            }
            Some(libc::ENOTDIR) if kind == FileKind::Directory => PathRefusal::NotDirectory,
            _ => PathRefusal::Io(e),
        })?;
    let meta = file.metadata().map_err(PathRefusal::Io)?;
    match kind {
        FileKind::File if !meta.is_file() => return Err(PathRefusal::NotRegularFile),
        FileKind::Directory if !meta.is_dir() => return Err(PathRefusal::NotDirectory),
        _ => {}
    }
    check_owner(&meta)?;
    let mode = meta.mode() & 0o7777;
    let wanted = new_mode(mode) & 0o7777;
    if wanted != mode {
        // File::set_permissions is fchmod on the open descriptor.
        file.set_permissions(std::fs::Permissions::from_mode(wanted))
            .map_err(PathRefusal::Io)?;
    }
    Ok(wanted)
}

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A node of this run, named `name`, with iceoryx2's signal handlers disabled: the processes
/// handle SIGINT/SIGTERM themselves (iceoryx2 would otherwise install handlers on the first
/// `Node::wait`, after which SIGTERM no longer terminates the process).
pub fn create_node(cfg: &Config, name: &str) -> Result<IpcNode, ServiceError> {
    let node_name = NodeName::new(name).map_err(|_| ServiceError::InvalidName {
        name: name.to_string(),
    })?;
    let root = PathBuf::from(cfg.global.root_path().to_string());
    make_private_run_root(&root)?;
    let node = NodeBuilder::new()
        .config(cfg)
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|source| ServiceError::Node {
            name: name.to_string(),
            source,
        })?;
    restrict_segments_in(Path::new(SHM_DIR), &cfg.global.prefix.to_string())?;
    Ok(node)
}

/// Creates the run folder `root` (and missing parents) owner-only, or narrows an existing one
/// to `0700`: iceoryx2 keeps the run's node and service descriptions there. A `root` in the
/// default run base is used only once the base passed [`check_run_base`]; a symlink or a folder
/// of another user at `root` is refused.
fn make_private_run_root(root: &Path) -> Result<(), ServiceError> {
    if root.parent() == Some(runs_base_path_in(&std::env::temp_dir()).as_path()) {
        runs_base()?;
    }
    create_private_dir(root)?;
    chmod_nofollow(root, FileKind::Directory, |_| PRIVATE_DIR_MODE)?;
    Ok(())
}

/// Takes group and other access off every shared-memory segment in `dir` (`/dev/shm` for a
/// run) whose name starts with the namespace `prefix`; returns how many it changed.
/// iceoryx2 creates the data segments `0600` already, but its per-namespace node counter
/// (`..global_mgmt`) `0666`, so that any user may start a node: a run admits its own user only.
/// Every entry is narrowed with [`chmod_nofollow`]: a symlink, a non-regular file or an entry of
/// another user with the namespace's prefix is not changed (nor its target) and, after every
/// other entry was narrowed, the first such refusal is returned. An entry that vanished
/// meanwhile (a node of the run removed it) is skipped.
pub fn restrict_segments_in(dir: &Path, prefix: &str) -> Result<usize, ServiceError> {
    use std::os::unix::fs::MetadataExt;
    let entries = std::fs::read_dir(dir).map_err(|e| ServiceError::Refused {
        path: dir.to_path_buf(),
        reason: PathRefusal::Io(e),
    })?;
    let mut narrowed = 0;
    let mut first_refusal = None;
    for e in entries.flatten() {
        if !e.file_name().to_string_lossy().starts_with(prefix) {
            continue;
        }
        let path = e.path();
        let meta = match std::fs::symlink_metadata(&path) {
            Ok(m) => m,
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => continue,
            Err(err) => {
                first_refusal.get_or_insert((path, PathRefusal::Io(err)));
                continue;
            }
        };
        // Refused from lstat already, without opening: a symlink, a device, a FIFO, a folder,
        // an entry of another user.
        let refusal = if meta.file_type().is_symlink() {
            Some(PathRefusal::Symlink)
        } else if !meta.is_file() {
            Some(PathRefusal::NotRegularFile)
        } else if meta.uid() != euid() {
            Some(PathRefusal::Owner {
                uid: meta.uid(),
                expected: euid(),
            })
        } else {
            None
        };
        if let Some(r) = refusal {
            first_refusal.get_or_insert((path, r));
            continue;
        }
        if meta.mode() & 0o077 == 0 {
            continue;
        }
        match set_mode_nofollow(&path, FileKind::File, |m| m & !0o077) {
            Ok(_) => narrowed += 1,
            Err(PathRefusal::Io(err)) if err.kind() == std::io::ErrorKind::NotFound => {}
            Err(r) => {
                first_refusal.get_or_insert((path, r));
            }
        }
    }
    match first_refusal {
        None => Ok(narrowed),
        Some((path, reason)) => Err(ServiceError::Refused { path, reason }),
    }
}

/// Files of the namespace that other users could open: a mode with group or other bits, or a
/// run folder other users may enter. Empty for a run of this crate's [`create_node`].
pub fn files_open_to_others(namespace: &str, root: &Path) -> Vec<(PathBuf, u32)> {
    use std::os::unix::fs::PermissionsExt;
    let mut open = Vec::new();
    let mut check = |p: PathBuf| {
        if let Ok(meta) = std::fs::metadata(&p) {
            let mode = meta.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                open.push((p, mode));
            }
        }
    };
    check(root.to_path_buf());
    for f in leftover_files_in(namespace, root) {
        check(f);
    }
    open
}

/// Opens (or creates) the service `spec` for payload `T` with exactly `spec`'s settings.
pub fn open<T: Debug + ZeroCopySend + 'static>(
    node: &IpcNode,
    spec: &ServiceSpec,
) -> Result<Service<T>, ServiceError> {
    let name = ServiceName::new(spec.name).map_err(|_| ServiceError::InvalidName {
        name: spec.name.to_string(),
    })?;
    node.service_builder(&name)
        .publish_subscribe::<T>()
        .max_publishers(spec.max_publishers)
        .max_subscribers(spec.max_subscribers)
        .max_nodes(spec.max_nodes)
        .history_size(spec.history_size)
        .subscriber_max_buffer_size(spec.subscriber_max_buffer_size)
        .enable_safe_overflow(spec.safe_overflow)
        .open_or_create()
        .map_err(|source| ServiceError::Open {
            service: spec.name,
            source,
        })
}

/// Every axis's sensor frame of a sample instant, one [`MachineFrame`] per sample.
pub fn sensor_service(node: &IpcNode) -> Result<Service<MachineFrame>, ServiceError> {
    open(node, &SENSOR)
}

/// Every axis's drive command of a cycle, one [`MachineCommand`] per cycle.
pub fn drive_command_service(node: &IpcNode) -> Result<Service<MachineCommand>, ServiceError> {
    open(node, &DRIVE_COMMAND)
}

pub fn plan_service(node: &IpcNode) -> Result<Service<PlanChunk>, ServiceError> {
    open(node, &PLAN)
}

pub fn control_request_service(node: &IpcNode) -> Result<Service<ControlRequest>, ServiceError> {
    open(node, &CONTROL_REQUEST)
}

pub fn control_reply_service(node: &IpcNode) -> Result<Service<ControlReply>, ServiceError> {
    open(node, &CONTROL_REPLY)
}

pub fn telemetry_service(node: &IpcNode) -> Result<Service<Telemetry>, ServiceError> {
    open(node, &TELEMETRY)
}

pub fn events_service(node: &IpcNode) -> Result<Service<AxisEvent>, ServiceError> {
    open(node, &EVENTS)
}

pub fn supervisor_command_service(
    node: &IpcNode,
) -> Result<Service<SupervisorCommand>, ServiceError> {
    open(node, &SUPERVISOR_COMMAND)
}

pub fn supervisor_reply_service(node: &IpcNode) -> Result<Service<SupervisorReply>, ServiceError> {
    open(node, &SUPERVISOR_REPLY)
}

pub fn moves_service(node: &IpcNode) -> Result<Service<MoveDone>, ServiceError> {
    open(node, &MOVES)
}

pub fn bridge_command_service(node: &IpcNode) -> Result<Service<SupervisorCommand>, ServiceError> {
    open(node, &BRIDGE_COMMAND)
}

pub fn bridge_reply_service(node: &IpcNode) -> Result<Service<SupervisorReply>, ServiceError> {
    open(node, &BRIDGE_REPLY)
}

/// A publisher that never blocks: on a safe-overflow service the oldest sample is overwritten;
/// on a non-overflowing service a full subscriber makes `send` fail with
/// `SendError::UnableToDeliver` (delivered to every other subscriber).
/// Create it on the thread that uses it, before any loop (ports are not `Send`).
pub fn publisher<T: Debug + ZeroCopySend + 'static>(
    service: &Service<T>,
) -> Result<Pub<T>, ServiceError> {
    let builder = service.publisher_builder();
    let builder = if service.static_config().has_safe_overflow() {
        builder
    } else {
        builder
            .set_backpressure_handler(|_: &BackpressureInfo| BackpressureAction::DiscardDataAndFail)
    };
    builder.create().map_err(|source| ServiceError::Publisher {
        service: service.name().as_str().to_string(),
        source,
    })
}

/// A subscriber with the service's full buffer.
pub fn subscriber<T: Debug + ZeroCopySend + 'static>(
    service: &Service<T>,
) -> Result<Sub<T>, ServiceError> {
    service
        .subscriber_builder()
        .create()
        .map_err(|source| ServiceError::Subscriber {
            service: service.name().as_str().to_string(),
            source,
        })
}

/// Removes the stale resources of every dead node of `cfg`'s namespace; returns how many dead
/// nodes were cleaned. A killed child must be reaped (`waitpid`) first, or it still counts as
/// alive.
pub fn cleanup_dead_nodes(cfg: &Config) -> Result<usize, ServiceError> {
    let mut cleaned = 0;
    IpcNode::list(cfg, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|source| ServiceError::List { source })?;
    Ok(cleaned)
}

/// Number of nodes of `cfg`'s namespace that are alive.
pub fn alive_nodes(cfg: &Config) -> Result<usize, ServiceError> {
    let mut alive = 0;
    IpcNode::list(cfg, |state| {
        if let NodeState::Alive(_) = state {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|source| ServiceError::List { source })?;
    Ok(alive)
}

/// Every file a namespace may have left behind: entries of [`SHM_DIR`] whose name starts with
/// the namespace, and every file under `root` (iceoryx2 keeps node and service descriptions
/// there, named with the prefix). Empty once every node of the run is gone.
pub fn leftover_files_in(namespace: &str, root: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(namespace) {
                found.push(e.path());
            }
        }
    }
    collect_files(root, &mut found);
    found.sort();
    found
}

/// [`leftover_files_in`] for the run folder [`default_run_root`]`(namespace)` (an unsafe run
/// base is refused, not listed).
pub fn leftover_files(namespace: &str) -> Result<Vec<PathBuf>, ServiceError> {
    Ok(leftover_files_in(namespace, &default_run_root(namespace)?))
}

fn collect_files(dir: &Path, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            collect_files(&p, found);
        } else {
            found.push(p);
        }
    }
}

/// Cleans the dead nodes of the namespace; when no node of it is alive, also removes the
/// namespace's global management segment (`/dev/shm/<prefix>..._node.0_10_0.global_mgmt`, a
/// node counter iceoryx2 0.10 creates with the first node and never removes by itself) and,
/// when no file is left, the run folder `root` (only if it lies inside the temp dir or its path
/// contains the namespace, so a wrong path cannot delete anything else; only empty folders are
/// removed). Returns the files still left (non-empty while nodes of the run are alive).
///
/// Call it only when no process of the run will create a node any more (the launcher, after
/// reaping its children): a node created concurrently could lose its management segment.
pub fn remove_namespace(cfg: &Config, namespace: &str, root: &Path) -> Vec<PathBuf> {
    let _ = cleanup_dead_nodes(cfg);
    if matches!(alive_nodes(cfg), Ok(0)) {
        // SAFETY: no node of this namespace is alive, and the caller guarantees none is being
        // created; the segment only numbers nodes and is recreated by the next node.
        let _ = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(cfg) };
    }
    let left = leftover_files_in(namespace, root);
    let removable = root.starts_with(std::env::temp_dir())
        || root
            .to_string_lossy()
            .contains(namespace.trim_end_matches('_'));
    if left.is_empty() && removable && root.is_dir() {
        // Only empty folders remain; remove_dir (not remove_dir_all) of each, deepest first.
        remove_empty_dirs(root);
    }
    left
}

/// For a process of a run, after it dropped its node: if the launcher `parent_pid` is gone
/// (killed, so nobody else will clean up before the next launcher starts), cleans the dead
/// nodes of the namespace (the launcher's among them) and, once no node is alive, removes what
/// the run left. Each child of a killed launcher calls it on its way out; whichever is last
/// finds no live node and removes the rest. Returns the files still left, `None` when the
/// launcher is alive (it cleans up itself).
pub fn clean_up_if_launcher_gone(
    parent_pid: Option<i32>,
    namespace: &str,
    root: &Path,
) -> Option<Vec<PathBuf>> {
    let parent = parent_pid?;
    // SAFETY: getppid has no preconditions.
    if unsafe { libc::getppid() } == parent {
        return None;
    }
    let cfg = run_config(namespace, root).ok()?;
    Some(remove_namespace(&cfg, namespace, root))
}

fn remove_empty_dirs(dir: &Path) {
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            if e.path().is_dir() {
                remove_empty_dirs(&e.path());
            }
        }
    }
    let _ = std::fs::remove_dir(dir);
}

/// A run's namespace, its config and its folder; on drop, after every node of the run is gone,
/// cleans dead nodes and removes the (then empty) run folder. Drop it last, after the nodes.
#[derive(Debug)]
pub struct NamespaceGuard {
    namespace: String,
    root: PathBuf,
    config: Config,
}

impl NamespaceGuard {
    /// A fresh namespace from `tag` with its folder [`default_run_root`].
    pub fn new(tag: &str) -> Result<Self, ServiceError> {
        let namespace = new_namespace(tag);
        let root = default_run_root(&namespace)?;
        Self::with_root(namespace, root)
    }

    /// An explicit namespace and run folder (the launcher passes both to its children).
    pub fn with_root(namespace: String, root: PathBuf) -> Result<Self, ServiceError> {
        let config = run_config(&namespace, &root)?;
        Ok(Self {
            namespace,
            root,
            config,
        })
    }

    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Files of the namespace that exist now.
    pub fn leftover_files(&self) -> Vec<PathBuf> {
        leftover_files_in(&self.namespace, &self.root)
    }
}

impl Drop for NamespaceGuard {
    fn drop(&mut self) {
        remove_namespace(&self.config, &self.namespace, &self.root);
    }
}
