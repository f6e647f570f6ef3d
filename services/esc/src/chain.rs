//! A ring of SubDevices as the wire connects them: one frame goes through every device in
//! order, each handling every datagram, and comes back as the last device returns it.
//!
//! Owns the order, the time each device sees the frame (for the DC receive times), the
//! returned frame's Ethernet header and the count of refused frames. It must not know what a
//! device does with a datagram, nor open sockets: frames are bytes, time is an argument.

use crate::frame::{self, DatagramMut, FrameError};
use crate::subdevice::{PortTimes, SubDevice};

/// The bit the ESCs set in the source MAC address of a frame they return (the "locally
/// administered" bit of the first byte), so that the master can tell its frames from theirs.
pub const RETURNED_SOURCE_MAC_BIT: u8 = 0x02;

/// The forwarding delay per device and direction, in ns: a frame reaches device `i` at
/// `now + i * hop`, turns at the last device and passes device `i` again on port 1 at
/// `now + (2 (n - 1) - i) * hop`. Default 150 ns (EBUS, ET1100-like).
pub const DEFAULT_HOP_DELAY_NS: u64 = 150;

/// What the chain has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ChainStats {
    pub frames: u64,
    pub datagrams: u64,
    pub malformed_frames: u64,
    pub last_error: Option<FrameError>,
}

/// SubDevices in ring order, position 0 next to the master.
#[derive(Debug)]
pub struct Chain {
    devices: Vec<SubDevice>,
    hop_delay_ns: u64,
    stats: ChainStats,
}

impl Chain {
    pub fn new(mut devices: Vec<SubDevice>) -> Self {
        let count = devices.len();
        for (position, device) in devices.iter_mut().enumerate() {
            device.set_downstream_connected(position + 1 < count);
        }
        Self {
            devices,
            hop_delay_ns: DEFAULT_HOP_DELAY_NS,
            stats: ChainStats::default(),
        }
    }

    pub fn with_hop_delay_ns(mut self, hop_delay_ns: u64) -> Self {
        self.hop_delay_ns = hop_delay_ns;
        self
    }

    pub fn devices(&self) -> &[SubDevice] {
        &self.devices
    }

    pub fn devices_mut(&mut self) -> &mut [SubDevice] {
        &mut self.devices
    }

    pub fn stats(&self) -> ChainStats {
        self.stats
    }

    /// Lets time pass for every device without a frame (EEPROM, delayed AL requests,
    /// watchdog, mailbox): call it from the emulator's loop even when no frame arrives, or a
    /// master that froze would never see the watchdog fire.
    pub fn poll(&mut self, now_ns: u64) {
        for device in &mut self.devices {
            device.poll(now_ns);
        }
    }

    /// Processes `frame` in place as the ring does, the frame the master sent arriving at
    /// `now_ns`. A malformed frame is refused untouched, counted, and its reason returned.
    /// The frame is not padded: [`frame::pad_to_minimum`] does that for a real wire.
    pub fn process_frame(&mut self, frame: &mut [u8], now_ns: u64) -> Result<(), FrameError> {
        if let Err(error) = frame::validate(frame) {
            self.stats.malformed_frames += 1;
            self.stats.last_error = Some(error);
            return Err(error);
        }
        self.stats.frames += 1;
        let count = self.devices.len() as u64;
        for (position, device) in self.devices.iter_mut().enumerate() {
            let position = position as u64;
            let arrival_ns = now_ns.saturating_add(position * self.hop_delay_ns);
            let return_ns = (position + 1 < count)
                .then(|| now_ns.saturating_add((2 * (count - 1) - position) * self.hop_delay_ns));
            let times = PortTimes {
                arrival_ns,
                return_ns,
            };
            device.poll(arrival_ns);
            let mut offset = Some(frame::FIRST_DATAGRAM_OFFSET);
            while let Some(at) = offset {
                let (span, next) = frame::span_at(frame, at);
                device.process_datagram(&mut DatagramMut::at(frame, span), times);
                offset = next;
            }
            device.poll(arrival_ns);
        }
        self.stats.datagrams += frame::spans(frame).count() as u64;
        if !self.devices.is_empty() {
            frame[6] |= RETURNED_SOURCE_MAC_BIT;
        }
        Ok(())
    }
}
