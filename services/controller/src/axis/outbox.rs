//! What one cycle sends besides its command: the events and replies of the cycle, in fixed
//! storage, which [`super::CycleOutput`] lends to the publisher.
//!
//! Owns the per-cycle arrays, the events' and replies' sequence numbers and the run's counts
//! (events emitted, events dropped for lack of room). An event beyond [`MAX_EVENTS_PER_CYCLE`] is
//! counted as dropped and reported as one `EventsDropped` event by a later cycle with room; a
//! reply beyond [`MAX_REPLIES_PER_CYCLE`] is not sent. Nothing here allocates or reads a clock
//! (stamps are passed in). It must not decide what is reported: the state machine does.

use ipc_types::messages::{AxisEvent, AxisState, ControlReply, EventKind, ReplyReason};

/// Most events one cycle can emit; more are counted as dropped.
pub const MAX_EVENTS_PER_CYCLE: usize = 8;
/// Most replies one cycle can emit.
pub const MAX_REPLIES_PER_CYCLE: usize = 8;

/// The outgoing events and replies of the current cycle.
pub(super) struct Outbox {
    events_total: u32,
    event_seq: u64,
    events: [AxisEvent; MAX_EVENTS_PER_CYCLE],
    n_events: usize,
    events_dropped: u64,
    replies: [ControlReply; MAX_REPLIES_PER_CYCLE],
    n_replies: usize,
    reply_seq: u64,
}

impl Outbox {
    pub(super) fn new() -> Self {
        Self {
            events_total: 0,
            event_seq: 0,
            events: [AxisEvent::default(); MAX_EVENTS_PER_CYCLE],
            n_events: 0,
            events_dropped: 0,
            replies: [ControlReply::default(); MAX_REPLIES_PER_CYCLE],
            n_replies: 0,
            reply_seq: 0,
        }
    }

    /// Empties the cycle's events and replies; sequence numbers and counts go on.
    pub(super) fn clear(&mut self) {
        self.n_events = 0;
        self.n_replies = 0;
    }

    /// An event stamped `now_ns` of cycle `cycle`, or one more dropped if the cycle is full.
    pub(super) fn event(
        &mut self,
        now_ns: u64,
        cycle: u64,
        kind: EventKind,
        value: f64,
        limit: f64,
    ) {
        self.events_total = self.events_total.saturating_add(1);
        if self.n_events < MAX_EVENTS_PER_CYCLE {
            self.event_seq += 1;
            self.events[self.n_events] =
                AxisEvent::new(self.event_seq, now_ns, cycle, kind, value, limit);
            self.n_events += 1;
        } else {
            self.events_dropped += 1;
        }
    }

    /// A reply stamped `now_ns` to `request_id`, with the axis's `state`; none if the cycle is
    /// full.
    pub(super) fn reply(
        &mut self,
        now_ns: u64,
        request_id: u64,
        reason: ReplyReason,
        state: AxisState,
    ) {
        if self.n_replies < MAX_REPLIES_PER_CYCLE {
            self.reply_seq += 1;
            self.replies[self.n_replies] =
                ControlReply::new(self.reply_seq, now_ns, request_id, reason, state);
            self.n_replies += 1;
        }
    }

    /// Reports the events dropped since the last report as one `EventsDropped` event, if there
    /// are any and the cycle has room for it.
    pub(super) fn report_dropped(&mut self, now_ns: u64, cycle: u64) {
        if self.events_dropped > 0 && self.n_events < MAX_EVENTS_PER_CYCLE {
            let dropped = self.events_dropped;
            self.events_dropped = 0;
            self.event(now_ns, cycle, EventKind::EventsDropped, dropped as f64, 0.0);
        }
    }

    /// The cycle's events so far.
    pub(super) fn events(&self) -> &[AxisEvent] {
        &self.events[..self.n_events]
    }

    /// The cycle's replies so far.
    pub(super) fn replies(&self) -> &[ControlReply] {
        &self.replies[..self.n_replies]
    }

    /// Events emitted over the run, dropped ones included.
    pub(super) fn events_total(&self) -> u32 {
        self.events_total
    }

    /// Events dropped and not yet reported.
    pub(super) fn events_dropped(&self) -> u64 {
        self.events_dropped
    }
}
