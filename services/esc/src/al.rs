//! The application-layer state machine (ETG.1000.6 6.4.1): the states, the AL status codes,
//! and which requested transitions are allowed.
//!
//! Owns the decision rules only. What must be configured for a state (mailbox, process data)
//! is checked by the SubDevice, which knows its sync managers.

/// The AL states; the one type the ESC core and the CoE server share.
pub use crate::coe::AlState;

impl AlState {
    /// The code in the AL control and status registers' low nibble.
    pub fn code(self) -> u8 {
        match self {
            AlState::Init => 0x01,
            AlState::PreOp => 0x02,
            AlState::Bootstrap => 0x03,
            AlState::SafeOp => 0x04,
            AlState::Op => 0x08,
        }
    }

    /// The order of the states on the way up; Bootstrap sits beside PRE-OP.
    fn rank(self) -> u8 {
        match self {
            AlState::Init => 0,
            AlState::PreOp | AlState::Bootstrap => 1,
            AlState::SafeOp => 2,
            AlState::Op => 3,
        }
    }

    pub fn is_above(self, other: AlState) -> bool {
        self.rank() > other.rank()
    }
}

/// Bit 4 of AL control (acknowledge) and of AL status (error indication).
pub const AL_ERROR_FLAG: u8 = 0x10;
pub const AL_STATE_MASK: u8 = 0x0F;

/// An AL status code (register 0x0134), ETG.1000.6 Table 11.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AlStatusCode(pub u16);

impl AlStatusCode {
    pub const NO_ERROR: Self = Self(0x0000);
    pub const UNSPECIFIED_ERROR: Self = Self(0x0001);
    pub const INVALID_REQUESTED_STATE_CHANGE: Self = Self(0x0011);
    pub const UNKNOWN_REQUESTED_STATE: Self = Self(0x0012);
    pub const BOOTSTRAP_NOT_SUPPORTED: Self = Self(0x0013);
    pub const INVALID_MAILBOX_CONFIGURATION: Self = Self(0x0016);
    pub const SYNC_MANAGER_WATCHDOG: Self = Self(0x001B);
    pub const INVALID_OUTPUT_CONFIGURATION: Self = Self(0x001D);
    pub const INVALID_INPUT_CONFIGURATION: Self = Self(0x001E);
}

/// What a requested state means from the current one, before the configuration checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Request {
    /// Already there.
    Stay,
    Move(AlState),
    Refuse(AlStatusCode),
}

/// The transitions of ETG.1000.6 Figure 9: up one step at a time (Bootstrap only from and to
/// INIT), down to any lower state.
pub(crate) fn request(current: AlState, requested_code: u8) -> Request {
    let Some(requested) = AlState::from_code(requested_code & AL_STATE_MASK) else {
        return Request::Refuse(AlStatusCode::UNKNOWN_REQUESTED_STATE);
    };
    if requested == current {
        return Request::Stay;
    }
    use AlState::*;
    let allowed = matches!(
        (current, requested),
        (Init, PreOp)
            | (Init, Bootstrap)
            | (PreOp, SafeOp)
            | (SafeOp, Op)
            | (_, Init)
            | (Op, SafeOp)
            | (Op, PreOp)
            | (SafeOp, PreOp)
    ) && !(current == Bootstrap && requested != Init);
    if allowed {
        Request::Move(requested)
    } else {
        Request::Refuse(AlStatusCode::INVALID_REQUESTED_STATE_CHANGE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use AlState::*;

    #[test]
    fn up_one_step_down_any() {
        assert_eq!(request(Init, 0x02), Request::Move(PreOp));
        assert_eq!(request(PreOp, 0x04), Request::Move(SafeOp));
        assert_eq!(request(SafeOp, 0x08), Request::Move(Op));
        assert_eq!(request(Op, 0x01), Request::Move(Init));
        assert_eq!(request(Op, 0x02), Request::Move(PreOp));
        assert_eq!(request(Init, 0x03), Request::Move(Bootstrap));
        assert_eq!(request(Bootstrap, 0x01), Request::Move(Init));
        assert_eq!(request(PreOp, 0x02), Request::Stay);
    }

    #[test]
    fn skipping_states_and_unknown_codes_are_refused() {
        let invalid = Request::Refuse(AlStatusCode::INVALID_REQUESTED_STATE_CHANGE);
        assert_eq!(request(Init, 0x04), invalid);
        assert_eq!(request(Init, 0x08), invalid);
        assert_eq!(request(PreOp, 0x08), invalid);
        assert_eq!(request(Bootstrap, 0x02), invalid);
        assert_eq!(request(PreOp, 0x03), invalid);
        let unknown = Request::Refuse(AlStatusCode::UNKNOWN_REQUESTED_STATE);
        assert_eq!(request(Init, 0x05), unknown);
        assert_eq!(request(Init, 0x00), unknown);
        assert_eq!(request(Op, 0x0F), unknown);
    }

    #[test]
    fn codes_roundtrip() {
        for state in [Init, PreOp, Bootstrap, SafeOp, Op] {
            assert_eq!(AlState::from_code(state.code()), Some(state));
        }
        assert!(Op.is_above(SafeOp));
        assert!(!Bootstrap.is_above(PreOp));
    }
}
