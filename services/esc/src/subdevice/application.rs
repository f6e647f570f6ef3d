//! What the firmware behind one SubDevice does at the AL and the mailbox: the AL requests
//! with their checks and refusal codes (or the mirror of device emulation), the mailbox
//! handed to the [`crate::mailbox::MailboxHandler`] and its replies queued for SM1, and the
//! sync-manager watchdog's consequence.
//!
//! Owns those rules. It must not touch the wire: it runs on register writes and polls.

use super::{
    PendingAlRequest, SubDevice, MAILBOX_HEADER_LEN, SII_BOOTSTRAP_MAILBOX, SII_STANDARD_MAILBOX,
};
use crate::al::{self, AlState, AlStatusCode, AL_ERROR_FLAG, AL_STATE_MASK};
use crate::description::{AlBehaviour, ProcessDataDirection};
use crate::registers as reg;
use crate::sync_manager::{SmDirection, SmMode, SyncManagerConfig};

impl SubDevice {
    pub(super) fn check_watchdog(&mut self, now_ns: u64) {
        let time = self.watchdog_time_ns();
        let Some(last) = self.watchdog.last_trigger_ns else {
            return;
        };
        if self.watchdog.expired || time == 0 || now_ns.saturating_sub(last) <= time {
            return;
        }
        self.watchdog.expired = true;
        self.counters.watchdog_expiries += 1;
        let counter = &mut self.memory[usize::from(reg::SM_WATCHDOG_COUNTER)];
        *counter = counter.saturating_add(1);
        if matches!(self.al_behaviour, AlBehaviour::Application { .. })
            && self.al.state == AlState::Op
        {
            self.enter(AlState::SafeOp);
            self.fail(AlState::SafeOp, AlStatusCode::SYNC_MANAGER_WATCHDOG);
        }
    }

    pub(super) fn al_control_written(&mut self, now_ns: u64) {
        let written = [
            self.memory[usize::from(reg::AL_CONTROL)],
            self.memory[usize::from(reg::AL_CONTROL) + 1],
        ];
        match self.al_behaviour {
            AlBehaviour::DeviceEmulation => {
                self.al.mirrored = Some(written);
                if let Some(state) = AlState::from_code(written[0] & AL_STATE_MASK) {
                    self.enter(state);
                }
                self.al.error = written[0] & AL_ERROR_FLAG != 0;
                self.al_event = true;
            }
            AlBehaviour::Application { response_delay_ns } => {
                self.al.pending = Some(PendingAlRequest {
                    control: written[0],
                    due_ns: now_ns.saturating_add(response_delay_ns),
                });
                if response_delay_ns == 0 {
                    self.al.pending = None;
                    self.run_al_request(written[0]);
                }
            }
        }
    }

    pub(super) fn run_al_request(&mut self, control: u8) {
        let current = self.al.state;
        if self.al.error {
            if control & AL_ERROR_FLAG != 0 {
                self.al.error = false;
                self.al.code = AlStatusCode::NO_ERROR;
                self.al_event = true;
            } else {
                let upward = AlState::from_code(control & AL_STATE_MASK)
                    .is_none_or(|requested| requested.is_above(current));
                if upward {
                    return;
                }
            }
        }
        match al::request(current, control) {
            al::Request::Stay => {}
            al::Request::Refuse(code) => self.fail(current, code),
            al::Request::Move(target) => match self.check_configuration(current, target) {
                Ok(()) => self.enter(target),
                Err(code) => self.fail(current, code),
            },
        }
    }

    pub(super) fn fail(&mut self, state: AlState, code: AlStatusCode) {
        self.al.state = state;
        self.al.error = true;
        self.al.code = code;
        self.al_event = true;
    }

    pub(super) fn enter(&mut self, target: AlState) {
        if !matches!(target, AlState::SafeOp | AlState::Op) {
            for state in &mut self.sync_managers {
                state.written = false;
            }
        }
        if target == AlState::Init {
            self.mailbox_replies.clear();
            self.last_mailbox_reply = None;
            for state in &mut self.sync_managers {
                state.reset_mailbox();
            }
        }
        if self.al.state != target {
            self.al_event = true;
            if let Some(handler) = self.mailbox_handler.as_mut() {
                handler.on_al_state(target);
            }
        }
        self.al.state = target;
        if !self.al.error {
            self.al.code = AlStatusCode::NO_ERROR;
        }
    }

    pub(super) fn check_configuration(
        &self,
        current: AlState,
        target: AlState,
    ) -> Result<(), AlStatusCode> {
        match (current, target) {
            (AlState::Init, AlState::PreOp) => self.check_mailbox(SII_STANDARD_MAILBOX, false),
            (AlState::Init, AlState::Bootstrap) => self.check_mailbox(SII_BOOTSTRAP_MAILBOX, true),
            (AlState::PreOp, AlState::SafeOp) => self.check_process_data(),
            _ => Ok(()),
        }
    }

    /// The mailbox channels SM0 (out) and SM1 (in) must be the ones the SII describes.
    pub(super) fn check_mailbox(
        &self,
        sii_words: u32,
        bootstrap: bool,
    ) -> Result<(), AlStatusCode> {
        let word = |offset: u32| self.eeprom.word(sii_words + offset);
        let (out_start, out_len, in_start, in_len) = (word(0), word(1), word(2), word(3));
        if out_len == 0 && in_len == 0 {
            return if bootstrap {
                Err(AlStatusCode::BOOTSTRAP_NOT_SUPPORTED)
            } else {
                Ok(())
            };
        }
        let expect = |sm: usize, start: u16, len: u16, direction: SmDirection| {
            let config = self.sm_config(sm);
            config.enabled
                && config.mode() == SmMode::Mailbox
                && config.direction() == direction
                && config.start == start
                && config.length == len
        };
        if self.sync_managers.len() >= 2
            && expect(0, out_start, out_len, SmDirection::MasterWrites)
            && expect(1, in_start, in_len, SmDirection::MasterReads)
        {
            Ok(())
        } else {
            Err(AlStatusCode::INVALID_MAILBOX_CONFIGURATION)
        }
    }

    /// The process-data channels must be the ones the application expects: the mailbox
    /// protocol's (e.g. CoE's current PDO assignment) if it gives them, else the description's.
    pub(super) fn check_process_data(&self) -> Result<(), AlStatusCode> {
        let expected_channels = self
            .mailbox_handler
            .as_ref()
            .and_then(|handler| handler.process_data())
            .unwrap_or_else(|| self.description.process_data.clone());
        for wanted in [ProcessDataDirection::Outputs, ProcessDataDirection::Inputs] {
            for expected in expected_channels.iter().filter(|pd| pd.direction == wanted) {
                let exists = usize::from(expected.sm) < self.sync_managers.len();
                let config = if exists {
                    self.sm_config(usize::from(expected.sm))
                } else {
                    SyncManagerConfig::default()
                };
                let direction = match wanted {
                    ProcessDataDirection::Outputs => SmDirection::MasterWrites,
                    ProcessDataDirection::Inputs => SmDirection::MasterReads,
                };
                let matches = config.enabled
                    && config.mode() == SmMode::Buffered
                    && config.direction() == direction
                    && config.length == expected.length;
                if expected.length > 0 && !matches {
                    return Err(match wanted {
                        ProcessDataDirection::Outputs => AlStatusCode::INVALID_OUTPUT_CONFIGURATION,
                        ProcessDataDirection::Inputs => AlStatusCode::INVALID_INPUT_CONFIGURATION,
                    });
                }
            }
        }
        Ok(())
    }

    pub(super) fn mailbox_channel(&self, direction: SmDirection) -> Option<usize> {
        (0..self.sync_managers.len()).find(|&index| {
            let config = self.sm_config(index);
            config.is_active()
                && config.mode() == SmMode::Mailbox
                && config.direction() == direction
        })
    }

    pub(super) fn service_mailbox(&mut self) {
        if let Some(index) = self.mailbox_channel(SmDirection::MasterWrites) {
            if self.sync_managers[index].mailbox_full {
                self.sync_managers[index].complete_read();
                self.counters.mailbox_requests += 1;
                let config = self.sm_config(index);
                let start = usize::from(config.start);
                let sm_len = usize::from(config.length);
                let header = |offset: usize| self.memory.get(start + offset).copied().unwrap_or(0);
                let declared = usize::from(u16::from_le_bytes([header(0), header(1)]));
                let len = (MAILBOX_HEADER_LEN + declared).min(sm_len);
                let request = &self.memory[start..start + len];
                match self.mailbox_handler.as_mut() {
                    Some(handler) => self.mailbox_replies.extend(handler.on_mailbox(request)),
                    None => self.counters.mailbox_requests_unanswered += 1,
                }
            }
        }
        if let Some(index) = self.mailbox_channel(SmDirection::MasterReads) {
            if !self.sync_managers[index].mailbox_full {
                if let Some(reply) = self.mailbox_replies.pop_front() {
                    self.load_mailbox_reply(index, &reply);
                    self.counters.mailbox_replies += 1;
                    self.last_mailbox_reply = Some(reply);
                }
            }
        }
    }

    pub(super) fn load_mailbox_reply(&mut self, index: usize, reply: &[u8]) {
        let config = self.sm_config(index);
        let start = usize::from(config.start);
        let sm_len = usize::from(config.length);
        if start + sm_len > self.memory.len() {
            return;
        }
        if reply.len() > sm_len {
            self.counters.mailbox_replies_truncated += 1;
        }
        let len = reply.len().min(sm_len);
        self.memory[start..start + len].copy_from_slice(&reply[..len]);
        self.memory[start + len..start + sm_len].fill(0);
        self.sync_managers[index].complete_write();
    }
}
