//! `[zenoh]` of the launch file: how the bridge talks to the network, checked before anything
//! moves, and the Zenoh session configurations made from it.
//!
//! Two sessions, so that who may command is decided by Zenoh's own authentication and not by
//! anything a peer says about itself:
//! - the *telemetry* session listens on `listen` (and connects to `connect`): anyone who
//!   reaches it sees the run; a command sent there is refused, logged and counted;
//! - the *command* session (only with `commands = true`) listens on `command_listen` with
//!   Zenoh's user/password authentication (`users_file`, one `user:password` per line): a peer
//!   without a valid pair never completes the handshake; what it sends here is passed on.
//!
//! Multicast scouting and gossip are off unless turned on here, so the bridge only ever talks to
//! the endpoints named.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Largest telemetry decimation (1 = every record).
pub const MAX_TELEMETRY_EVERY: u32 = 1000;
/// Bounds of the bridge's own outgoing queue, messages.
pub const QUEUE_RANGE: (usize, usize) = (16, 1 << 20);

/// The `[zenoh]` section.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohSection {
    /// Start the bridge with every `flexaxis run` (as `--zenoh` does). Default false.
    pub enabled: bool,
    /// Zenoh mode of the sessions: `peer` (default), `client` or `router`.
    pub mode: String,
    /// Endpoints the telemetry session listens on. Default `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints it connects to (a router, another peer). Default none.
    pub connect: Vec<String>,
    /// This machine's name in the keys (`flexaxis/<machine>/...`). Default: the host name.
    pub machine: String,
    /// Publish every N-th telemetry record of each axis (1 = the full 1 kHz). Default 1.
    pub telemetry_every: u32,
    /// The bridge's own queue between shared memory and the network, messages; when the network
    /// is slower, what does not fit is dropped and counted. Default 4096.
    pub queue: usize,
    /// Zenoh multicast scouting. Default false.
    pub multicast_scouting: bool,
    /// Zenoh gossip scouting. Default false.
    pub gossip: bool,
    /// Take supervision commands (start cycles, hold, stop, law) on the command session.
    /// Default false.
    pub commands: bool,
    /// Endpoints of the authenticated command session. Default `tcp/127.0.0.1:7448`.
    pub command_listen: Vec<String>,
    /// Zenoh user/password dictionary of the command session (`user:password` lines), relative
    /// to the launch file's folder. Required with `commands = true`.
    pub users_file: Option<String>,
}

impl Default for ZenohSection {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            machine: default_machine_name(),
            telemetry_every: 1,
            queue: 4096,
            multicast_scouting: false,
            gossip: false,
            commands: false,
            command_listen: vec!["tcp/127.0.0.1:7448".into()],
            users_file: None,
        }
    }
}

/// The host name, made a valid key chunk (`machine` when there is none).
pub fn default_machine_name() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    let name: String = host
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    if name.is_empty() {
        "machine".into()
    } else {
        name
    }
}

/// A refused `[zenoh]` section: the field and what it must be.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ConfigError {
    #[error("[zenoh] {field} = {value:?}: {must}")]
    Invalid {
        field: &'static str,
        value: String,
        must: String,
    },
    #[error("[zenoh]: {0}")]
    Parse(String),
}

fn invalid(field: &'static str, value: impl ToString, must: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field,
        value: value.to_string(),
        must: must.into(),
    }
}

/// Endpoint protocols this build has (`transport_tcp` only).
const PROTOCOLS: [&str; 1] = ["tcp"];

/// `proto/host:port` with a protocol this build has and a port 1 ..= 65535 (a listener may
/// give 0: the system picks one).
pub fn check_endpoint(field: &'static str, e: &str, listening: bool) -> Result<(), ConfigError> {
    let must = format!(
        "an endpoint `proto/host:port` with proto one of {PROTOCOLS:?} and port 1 ..= 65535{}",
        if listening { " (or 0)" } else { "" }
    );
    let Some((proto, addr)) = e.split_once('/') else {
        return Err(invalid(field, e, must));
    };
    let addr = addr.split('#').next().unwrap_or(addr);
    let port = addr
        .rsplit_once(':')
        .and_then(|(host, p)| (!host.is_empty()).then_some(p))
        .and_then(|p| p.parse::<u16>().ok());
    match port {
        Some(p) if PROTOCOLS.contains(&proto) && (p > 0 || listening) => Ok(()),
        _ => Err(invalid(field, e, must)),
    }
}

impl ZenohSection {
    /// The `[zenoh]` table of a launch file's text, if it has one; not yet validated (a
    /// relative `users_file` is resolved first: [`Self::resolve_paths`], then
    /// [`Self::validate`]).
    pub fn from_launch_text(text: &str) -> Result<Option<Self>, ConfigError> {
        let table: toml::Table =
            toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        let Some(section) = table.get("zenoh") else {
            return Ok(None);
        };
        let s: ZenohSection = section
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Parse(e.message().to_string()))?;
        Ok(Some(s))
    }

    /// Every field within its limits; the users file readable with `commands = true`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !matches!(self.mode.as_str(), "peer" | "client" | "router") {
            return Err(invalid("mode", &self.mode, "one of peer, client, router"));
        }
        if !crate::keys::valid_chunk(&self.machine) {
            return Err(invalid(
                "machine",
                &self.machine,
                "1 to 64 of A-Z a-z 0-9 - _ . (one chunk of a key: no /, no wildcards)",
            ));
        }
        if self.listen.is_empty() && self.connect.is_empty() {
            return Err(invalid(
                "listen",
                "[]",
                "at least one endpoint in listen or connect",
            ));
        }
        for e in &self.listen {
            check_endpoint("listen", e, true)?;
        }
        for e in &self.connect {
            check_endpoint("connect", e, false)?;
        }
        if !(1..=MAX_TELEMETRY_EVERY).contains(&self.telemetry_every) {
            return Err(invalid(
                "telemetry_every",
                self.telemetry_every,
                format!("1 ..= {MAX_TELEMETRY_EVERY} (1 = every record)"),
            ));
        }
        if !(QUEUE_RANGE.0..=QUEUE_RANGE.1).contains(&self.queue) {
            return Err(invalid(
                "queue",
                self.queue,
                format!("{} ..= {} messages", QUEUE_RANGE.0, QUEUE_RANGE.1),
            ));
        }
        if self.commands {
            if self.command_listen.is_empty() {
                return Err(invalid(
                    "command_listen",
                    "[]",
                    "at least one endpoint with commands = true",
                ));
            }
            for e in &self.command_listen {
                check_endpoint("command_listen", e, true)?;
                if self.listen.contains(e) {
                    return Err(invalid(
                        "command_listen",
                        e,
                        "an endpoint of its own (not one of listen): it is the authenticated one",
                    ));
                }
            }
            match &self.users_file {
                None => {
                    return Err(invalid(
                        "users_file",
                        "none",
                        "a user/password file (`user:password` lines) with commands = true",
                    ))
                }
                Some(f) => check_users_file(Path::new(f))?,
            }
        }
        Ok(())
    }

    /// `users_file` made absolute against the launch file's folder.
    pub fn resolve_paths(&mut self, launch_dir: &Path) {
        if let Some(f) = &self.users_file {
            if Path::new(f).is_relative() {
                self.users_file = Some(launch_dir.join(f).display().to_string());
            }
        }
    }

    /// The telemetry session's configuration.
    pub fn telemetry_session(&self) -> Result<zenoh::Config, ConfigError> {
        session_config(&SessionSpec {
            mode: &self.mode,
            listen: &self.listen,
            connect: &self.connect,
            multicast: self.multicast_scouting,
            gossip: self.gossip,
            auth: Auth::None,
        })
    }

    /// The command session's configuration (user/password authentication on accept).
    pub fn command_session(&self) -> Result<zenoh::Config, ConfigError> {
        let Some(file) = &self.users_file else {
            return Err(invalid(
                "users_file",
                "none",
                "required with commands = true",
            ));
        };
        session_config(&SessionSpec {
            mode: &self.mode,
            listen: &self.command_listen,
            connect: &[],
            multicast: false,
            gossip: false,
            auth: Auth::Dictionary(file),
        })
    }
}

/// A users file: readable, at least one `user:password` line, none empty on either side.
fn check_users_file(path: &Path) -> Result<(), ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        invalid(
            "users_file",
            path.display(),
            format!("a readable file ({e})"),
        )
    })?;
    let mut users = 0;
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match line.split_once(':') {
            Some((u, p)) if !u.is_empty() && !p.is_empty() => users += 1,
            _ => {
                return Err(invalid(
                    "users_file",
                    path.display(),
                    format!("`user:password` on every line (line {} is not)", i + 1),
                ))
            }
        }
    }
    if users == 0 {
        return Err(invalid(
            "users_file",
            path.display(),
            "at least one `user:password` line",
        ));
    }
    Ok(())
}

/// How a session authenticates.
#[derive(Debug, Clone, Copy)]
pub enum Auth<'a> {
    None,
    /// Accepting: peers must present a pair of this dictionary file.
    Dictionary(&'a str),
    /// Opening: present this user and password.
    User {
        user: &'a str,
        password: &'a str,
    },
}

/// What a session is made of.
#[derive(Debug, Clone, Copy)]
pub struct SessionSpec<'a> {
    pub mode: &'a str,
    pub listen: &'a [String],
    pub connect: &'a [String],
    pub multicast: bool,
    pub gossip: bool,
    pub auth: Auth<'a>,
}

/// A Zenoh configuration with exactly these endpoints and nothing discovered.
pub fn session_config(spec: &SessionSpec) -> Result<zenoh::Config, ConfigError> {
    let mut c = zenoh::Config::default();
    let mut set = |key: &'static str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| invalid(key_field(key), &value, format!("accepted by Zenoh ({e})")))
    };
    set("mode", json(spec.mode))?;
    set("listen/endpoints", json(&spec.listen))?;
    set("connect/endpoints", json(&spec.connect))?;
    set("scouting/multicast/enabled", json(&spec.multicast))?;
    set("scouting/gossip/enabled", json(&spec.gossip))?;
    // No Zenoh admin space plugins, no timestamps asked of peers: nothing beyond the keys.
    match spec.auth {
        Auth::None => {}
        Auth::Dictionary(file) => set("transport/auth/usrpwd/dictionary_file", json(file))?,
        Auth::User { user, password } => {
            set("transport/auth/usrpwd/user", json(user))?;
            set("transport/auth/usrpwd/password", json(password))?;
        }
    }
    Ok(c)
}

fn key_field(key: &'static str) -> &'static str {
    match key {
        "listen/endpoints" => "listen",
        "connect/endpoints" => "connect",
        "scouting/multicast/enabled" => "multicast_scouting",
        "scouting/gossip/enabled" => "gossip",
        k if k.starts_with("transport/auth") => "users_file",
        _ => "mode",
    }
}

/// A value as JSON text, as `insert_json5` takes it.
fn json<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Option<ZenohSection>, ConfigError> {
        let s = ZenohSection::from_launch_text(text)?;
        if let Some(s) = &s {
            s.validate()?;
        }
        Ok(s)
    }

    #[test]
    fn no_section_is_none_and_the_defaults_are_loopback_without_discovery() {
        assert_eq!(parse("[runtime]\ncycles = 2\n").unwrap(), None);
        let s = parse("[zenoh]\nmachine = \"m1\"\n").unwrap().unwrap();
        assert_eq!(s.listen, vec!["tcp/127.0.0.1:7447".to_string()]);
        assert!(!s.multicast_scouting && !s.gossip && !s.commands);
        let c = s.telemetry_session().unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("scouting/gossip/enabled").unwrap(), "false");
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7447"]"#
        );
    }

    #[test]
    fn bad_fields_are_named_with_their_limits() {
        let cases = [
            ("mode = \"broker\"", "mode"),
            ("machine = \"a/b\"", "machine"),
            ("listen = [\"udp/127.0.0.1:7447\"]", "listen"),
            ("listen = [\"tcp/127.0.0.1\"]", "listen"),
            ("connect = [\"tcp/127.0.0.1:0\"]", "connect"),
            ("telemetry_every = 0", "telemetry_every"),
            ("telemetry_every = 1001", "telemetry_every"),
            ("queue = 8", "queue"),
            ("commands = true", "users_file"),
            ("commands = true\ncommand_listen = []", "command_listen"),
            (
                "commands = true\ncommand_listen = [\"tcp/127.0.0.1:7447\"]",
                "command_listen",
            ),
            (
                "commands = true\nusers_file = \"/nonexistent/users\"",
                "users_file",
            ),
        ];
        for (body, field) in cases {
            let err = parse(&format!("[zenoh]\n{body}\n")).unwrap_err();
            match &err {
                ConfigError::Invalid { field: f, .. } => assert_eq!(*f, field, "{body}: {err}"),
                other => panic!("{body}: {other}"),
            }
        }
        assert!(matches!(
            parse("[zenoh]\nlisten_on = []\n").unwrap_err(),
            ConfigError::Parse(_)
        ));
    }

    #[test]
    fn commands_need_a_users_file_of_pairs() {
        let dir = std::env::temp_dir().join(format!("fx_zenoh_cfg_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("users");
        std::fs::write(&good, "operator:secret\n\n").unwrap();
        let bad = dir.join("bad");
        std::fs::write(&bad, "operator\n").unwrap();
        let with = |f: &Path| {
            parse(&format!(
                "[zenoh]\ncommands = true\nusers_file = \"{}\"\n",
                f.display()
            ))
        };
        let s = with(&good).unwrap().unwrap();
        let c = s.command_session().unwrap();
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7448"]"#
        );
        assert!(c
            .get_json("transport/auth/usrpwd/dictionary_file")
            .unwrap()
            .contains("users"));
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert!(with(&bad).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
