//! The wire server: receives the master's frames on a raw socket, lets the bus answer, pads
//! and returns them, and lets the bus's time pass on every wake, frame or not.
//!
//! Owns the loop, its clock (CLOCK_MONOTONIC, the bus's time base) and its counts. It must not
//! decide what a frame means (the [`FrameEndpoint`], e.g. [`VirtualBus`], does) nor pace
//! anything: it waits for frames with a short timeout so the bus is polled at least every
//! [`ServeOptions::receive_timeout`].

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use flexaxis_esc::frame::pad_to_minimum;
use flexaxis_esc::Chain;
use serde::{Deserialize, Serialize};

use crate::bus::{Disposition, DropReason, VirtualBus};
use crate::raw_socket::{RawSocket, RawSocketError, MAX_FRAME};

/// The source-MAC bit an ESC sets in a frame it returns: a frame with it is an answer (ours,
/// or another device's), never a master's request.
const RETURNED_SOURCE_MAC_BIT: u8 = flexaxis_esc::chain::RETURNED_SOURCE_MAC_BIT;

/// What answers frames: the run's [`VirtualBus`], or a bare [`Chain`] of devices without
/// models (e.g. a real device's SII image brought to OP).
pub trait FrameEndpoint {
    /// One frame that arrived at `now_ns`, processed in place.
    fn process(&mut self, frame: &mut [u8], now_ns: u64) -> Disposition;
    /// Time passes without a frame.
    fn poll(&mut self, now_ns: u64);
}

impl FrameEndpoint for VirtualBus {
    fn process(&mut self, frame: &mut [u8], now_ns: u64) -> Disposition {
        VirtualBus::process(self, frame, now_ns)
    }

    fn poll(&mut self, now_ns: u64) {
        VirtualBus::poll(self, now_ns);
    }
}

impl FrameEndpoint for Chain {
    fn process(&mut self, frame: &mut [u8], now_ns: u64) -> Disposition {
        match self.process_frame(frame, now_ns) {
            Ok(()) => Disposition::Answer,
            Err(error) => Disposition::Malformed(error),
        }
    }

    fn poll(&mut self, now_ns: u64) {
        Chain::poll(self, now_ns);
    }
}

/// The server's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServeOptions {
    /// Longest wait for a frame before the bus is polled. Default 250 us.
    pub receive_timeout: Duration,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            receive_timeout: Duration::from_micros(250),
        }
    }
}

/// What the server saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ServeCounters {
    /// Frames received from the wire (EtherType 0x88A4).
    pub frames_received: u64,
    /// Frames processed and sent back.
    pub answered: u64,
    /// Frames a fault switch swallowed: the cable was pulled.
    pub dropped_cable_pulled: u64,
    /// Frames a fault switch swallowed: lost on the way.
    pub dropped_lost: u64,
    /// Frames the ring refused as not valid EtherCAT.
    pub malformed: u64,
    /// Frames that were answers already (the returned-frame bit in their source MAC).
    pub foreign: u64,
    /// Answers the socket refused to send.
    pub send_errors: u64,
    /// Wakes of the loop, frame or timeout.
    pub wakes: u64,
}

/// The server's account at its end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServeSummary {
    pub interface: String,
    pub wall_time_s: f64,
    pub counters: ServeCounters,
}

/// Why the server stopped before it was asked to.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("receiving on {interface}: {source}")]
    Receive {
        interface: String,
        source: RawSocketError,
    },
}

/// CLOCK_MONOTONIC, ns: the bus's time base (the runtime's clock).
pub use flexaxis_rt::monotonic_ns;

/// Serves `endpoint` on `socket` until `stop` is set: each frame is processed at its arrival
/// time, padded to the Ethernet minimum and sent back unless the endpoint swallowed it; the
/// endpoint is polled on every wake. The lock on `endpoint` is held only while one frame or
/// poll is handled, so tests and the fault campaign may inspect and switch it meanwhile.
pub fn serve<E: FrameEndpoint>(
    endpoint: &Mutex<E>,
    socket: &RawSocket,
    stop: &AtomicBool,
    options: &ServeOptions,
) -> Result<ServeSummary, ServeError> {
    let started = Instant::now();
    let mut counters = ServeCounters::default();
    let mut buffer = [0u8; MAX_FRAME];
    let mut frame: Vec<u8> = Vec::with_capacity(MAX_FRAME);
    let lock = || {
        endpoint
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    };
    while !stop.load(Ordering::Relaxed) {
        let received = socket
            .recv(&mut buffer, options.receive_timeout)
            .map_err(|source| ServeError::Receive {
                interface: socket.interface().to_string(),
                source,
            })?;
        counters.wakes += 1;
        let now_ns = monotonic_ns();
        let Some(len) = received else {
            lock().poll(now_ns);
            continue;
        };
        counters.frames_received += 1;
        if buffer
            .get(6)
            .is_some_and(|b| b & RETURNED_SOURCE_MAC_BIT != 0)
        {
            counters.foreign += 1;
            lock().poll(now_ns);
            continue;
        }
        frame.clear();
        frame.extend_from_slice(&buffer[..len]);
        let disposition = lock().process(&mut frame, now_ns);
        match disposition {
            Disposition::Answer => {
                pad_to_minimum(&mut frame);
                match socket.send(&frame) {
                    Ok(()) => counters.answered += 1,
                    Err(_) => counters.send_errors += 1,
                }
            }
            Disposition::Dropped(DropReason::CablePulled) => counters.dropped_cable_pulled += 1,
            Disposition::Dropped(DropReason::Lost) => counters.dropped_lost += 1,
            Disposition::Malformed(_) => counters.malformed += 1,
        }
    }
    Ok(ServeSummary {
        interface: socket.interface().to_string(),
        wall_time_s: started.elapsed().as_secs_f64(),
        counters,
    })
}
