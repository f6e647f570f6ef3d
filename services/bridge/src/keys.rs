//! The key expressions of one machine (an interface: remote tools subscribe to them).
//!
//! - `flexaxis/<machine>/axis/<name>/state`: every telemetry record (or every N-th) of the axis;
//! - `flexaxis/<machine>/events`: every event;
//! - `flexaxis/<machine>/moves`: every finished move with its metrics;
//! - `flexaxis/<machine>/status`: a queryable answering [`crate::wire::Status`];
//! - `flexaxis/<machine>/command`: a queryable taking [`crate::wire::CommandRequest`].

/// The first chunk of every key.
pub const PREFIX: &str = "flexaxis";

/// Whether `name` can be one chunk of a key expression (no `/`, no wildcards, no reserved
/// characters), so a machine's keys never overlap another's.
pub fn valid_chunk(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

/// The keys of one machine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    machine: String,
}

impl Keys {
    /// `machine` must be a [`valid_chunk`] (the configuration checks it).
    pub fn new(machine: &str) -> Self {
        Self {
            machine: machine.to_string(),
        }
    }

    pub fn machine(&self) -> &str {
        &self.machine
    }

    pub fn state(&self, axis: &str) -> String {
        format!("{PREFIX}/{}/axis/{axis}/state", self.machine)
    }

    /// Every axis's state.
    pub fn all_states(&self) -> String {
        format!("{PREFIX}/{}/axis/*/state", self.machine)
    }

    pub fn events(&self) -> String {
        format!("{PREFIX}/{}/events", self.machine)
    }

    pub fn moves(&self) -> String {
        format!("{PREFIX}/{}/moves", self.machine)
    }

    pub fn status(&self) -> String {
        format!("{PREFIX}/{}/status", self.machine)
    }

    pub fn command(&self) -> String {
        format!("{PREFIX}/{}/command", self.machine)
    }

    /// Every machine's status, for a monitor that was not told the machine's name.
    pub fn any_status() -> String {
        format!("{PREFIX}/*/status")
    }

    /// The machine of a status key, if it is one.
    pub fn machine_of_status(key: &str) -> Option<&str> {
        let rest = key.strip_prefix(PREFIX)?.strip_prefix('/')?;
        let (machine, tail) = rest.split_once('/')?;
        (tail == "status" && valid_chunk(machine)).then_some(machine)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_of_a_machine() {
        let k = Keys::new("cell-1");
        assert_eq!(k.state("x"), "flexaxis/cell-1/axis/x/state");
        assert_eq!(k.events(), "flexaxis/cell-1/events");
        assert_eq!(k.moves(), "flexaxis/cell-1/moves");
        assert_eq!(k.status(), "flexaxis/cell-1/status");
        assert_eq!(k.command(), "flexaxis/cell-1/command");
        assert_eq!(Keys::machine_of_status(&k.status()), Some("cell-1"));
        assert_eq!(Keys::machine_of_status("flexaxis/cell-1/events"), None);
    }

    #[test]
    fn chunks_without_separators_or_wildcards() {
        for bad in ["", "a/b", "*", "**", "a?", "a$b", "a#", "é"] {
            assert!(!valid_chunk(bad), "{bad:?}");
        }
        assert!(valid_chunk("robot_3.cell-A"));
        assert!(!valid_chunk(&"a".repeat(65)));
    }
}
