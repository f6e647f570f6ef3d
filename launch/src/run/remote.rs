//! Commands from the Zenoh bridge (`flexaxis/bridge/command`): the launcher gives them to the
//! trajectory supervisor as its own and answers the bridge (`flexaxis/bridge/reply`) with the
//! supervisor's first reply. A remote Stop ends the run's work as Ctrl-C does (the launcher's
//! controlled stop follows); a remote StartCycles that the supervisor accepts becomes the
//! cycles the run waits for. Nothing here reaches the controller.

use ipc_types::messages::{
    Limits, ReplyReason, SeqGate, SupervisorCommand, SupervisorCommandKind, SupervisorReply,
};
use ipc_types::services::{self, IpcNode, Pub, Sub};

/// The launcher's end of the bridge's channel.
pub struct RemoteLink {
    commands: Sub<SupervisorCommand>,
    replies: Pub<SupervisorReply>,
    gate: SeqGate,
    reply_seq: u64,
    /// (the launcher's request id, the bridge's) of the commands passed on.
    forwarded: Vec<(u64, u64, SupervisorCommandKind)>,
    limits: Limits,
}

/// What the supervise loop does with a remote command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RemoteAction {
    /// End the work cycles with a controlled stop.
    Stop,
    /// Give this command to the trajectory supervisor (then [`RemoteLink::forwarded`]).
    Forward {
        bridge_id: u64,
        kind: SupervisorCommandKind,
    },
}

impl RemoteLink {
    pub fn open(node: &IpcNode, limits: Limits) -> anyhow::Result<Self> {
        Ok(Self {
            commands: services::subscriber(&services::bridge_command_service(node)?)?,
            replies: services::publisher(&services::bridge_reply_service(node)?)?,
            gate: SeqGate::new(),
            reply_seq: 0,
            forwarded: Vec::new(),
            limits,
        })
    }

    /// The valid commands that arrived (a Stop is answered here at once; an invalid one is
    /// rejected, counted by the gate, and answered BadRequest when it has an id).
    pub fn take(&mut self) -> anyhow::Result<Vec<RemoteAction>> {
        let mut out = Vec::new();
        while let Some(s) = self.commands.receive()? {
            let cmd = *s.payload();
            if self.gate.check(&cmd, &self.limits).is_err() {
                continue;
            }
            match cmd.kind() {
                Ok(SupervisorCommandKind::Stop) => {
                    tracing::warn!("stop from a remote supervisor (authenticated Zenoh peer)");
                    self.answer(cmd.request_id, ReplyReason::Ok)?;
                    out.push(RemoteAction::Stop);
                }
                Ok(
                    kind @ (SupervisorCommandKind::StartCycles { .. }
                    | SupervisorCommandKind::Hold
                    | SupervisorCommandKind::SetLaw { .. }),
                ) => {
                    tracing::info!(command = ?kind, "remote command passed to the trajectory supervisor");
                    out.push(RemoteAction::Forward {
                        bridge_id: cmd.request_id,
                        kind,
                    });
                }
                _ => self.answer(cmd.request_id, ReplyReason::BadRequest)?,
            }
        }
        Ok(out)
    }

    /// `launcher_id` is the supervisor's id of the command the bridge asked for as `bridge_id`.
    pub fn forwarded(&mut self, launcher_id: u64, bridge_id: u64, kind: SupervisorCommandKind) {
        self.forwarded.push((launcher_id, bridge_id, kind));
    }

    /// If `r` answers a forwarded command: relays it to the bridge and returns the command.
    pub fn relay(&mut self, r: &SupervisorReply) -> anyhow::Result<Option<SupervisorCommandKind>> {
        let Some(i) = self
            .forwarded
            .iter()
            .position(|(id, _, _)| *id == r.request_id)
        else {
            return Ok(None);
        };
        let (_, bridge_id, kind) = self.forwarded.swap_remove(i);
        self.reply_seq += 1;
        let mut answer = *r;
        answer.seq = self.reply_seq;
        answer.request_id = bridge_id;
        self.replies.send_copy(answer)?;
        Ok(Some(kind))
    }

    fn answer(&mut self, bridge_id: u64, reason: ReplyReason) -> anyhow::Result<()> {
        self.reply_seq += 1;
        let r = SupervisorReply::new(
            self.reply_seq,
            flexaxis_rt::monotonic_ns(),
            bridge_id,
            reason,
            0,
        );
        self.replies.send_copy(r)?;
        Ok(())
    }
}
