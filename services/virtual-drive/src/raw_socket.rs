//! A raw `AF_PACKET` socket for EtherCAT frames (EtherType 0x88A4) on one named interface.
//!
//! Needs CAP_NET_RAW (root). Receives only frames that arrive from the wire: its own
//! transmissions are ignored (`PACKET_IGNORE_OUTGOING`), so one end of a veth pair sees only
//! what the other end sent.

use std::io;
use std::os::fd::{AsRawFd, RawFd};
use std::time::Duration;

/// EtherType of EtherCAT frames.
pub const ETHERCAT_ETHERTYPE: u16 = 0x88A4;
/// The longest Ethernet frame without FCS, bytes.
pub const MAX_FRAME: usize = 1514;

/// Why a raw socket could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum RawSocketError {
    #[error("interface name {0:?}: 1 to 15 bytes without '/' or whitespace")]
    BadName(String),
    #[error("opening a raw socket needs CAP_NET_RAW (run as root): {0}")]
    Permission(io::Error),
    #[error("interface {name}: {source}")]
    Interface { name: String, source: io::Error },
    #[error("raw socket: {0}")]
    Io(#[from] io::Error),
}

/// A raw socket bound to one interface, receiving EtherCAT frames only.
#[derive(Debug)]
pub struct RawSocket {
    fd: RawFd,
    ifindex: i32,
    name: String,
}

/// Checks an interface name as the kernel would take it (IFNAMSIZ - 1 bytes).
pub fn check_interface_name(name: &str) -> Result<(), RawSocketError> {
    let ok = !name.is_empty()
        && name.len() < libc::IFNAMSIZ
        && !name.contains('/')
        && !name.chars().any(char::is_whitespace);
    if ok {
        Ok(())
    } else {
        Err(RawSocketError::BadName(name.to_string()))
    }
}

impl RawSocket {
    /// Opens a raw socket on `interface` for EtherType 0x88A4.
    pub fn open(interface: &str) -> Result<Self, RawSocketError> {
        check_interface_name(interface)?;
        let cname = std::ffi::CString::new(interface)
            .map_err(|_| RawSocketError::BadName(interface.to_string()))?;
        // SAFETY: a plain C string, read by the call only.
        let ifindex = unsafe { libc::if_nametoindex(cname.as_ptr()) };
        if ifindex == 0 {
            return Err(RawSocketError::Interface {
                name: interface.to_string(),
                source: io::Error::last_os_error(),
            });
        }
        let protocol = ETHERCAT_ETHERTYPE.to_be() as i32;
        // SAFETY: socket(2) with constant arguments.
        let fd = unsafe {
            libc::socket(
                libc::AF_PACKET,
                libc::SOCK_RAW | libc::SOCK_CLOEXEC,
                protocol,
            )
        };
        if fd < 0 {
            let e = io::Error::last_os_error();
            return Err(match e.raw_os_error() {
                Some(libc::EPERM) | Some(libc::EACCES) => RawSocketError::Permission(e),
                _ => RawSocketError::Io(e),
            });
        }
        let socket = Self {
            fd,
            ifindex: ifindex as i32,
            name: interface.to_string(),
        };
        let addr = socket.address();
        // SAFETY: `addr` is a valid sockaddr_ll of the size passed.
        let r = unsafe {
            libc::bind(
                fd,
                (&addr as *const libc::sockaddr_ll).cast(),
                std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(RawSocketError::Interface {
                name: interface.to_string(),
                source: io::Error::last_os_error(),
            });
        }
        let one: libc::c_int = 1;
        // SAFETY: an int option of the size passed. Older kernels lack the option: then
        // the socket also sees its own frames, which `recv` callers must tolerate.
        unsafe {
            libc::setsockopt(
                fd,
                libc::SOL_PACKET,
                libc::PACKET_IGNORE_OUTGOING,
                (&one as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            );
        }
        Ok(socket)
    }

    fn address(&self) -> libc::sockaddr_ll {
        libc::sockaddr_ll {
            sll_family: libc::AF_PACKET as u16,
            sll_protocol: ETHERCAT_ETHERTYPE.to_be(),
            sll_ifindex: self.ifindex,
            sll_hatype: 0,
            sll_pkttype: 0,
            sll_halen: 6,
            sll_addr: [0xff; 8],
        }
    }

    pub fn interface(&self) -> &str {
        &self.name
    }

    /// Sends one whole Ethernet frame (header included).
    pub fn send(&self, frame: &[u8]) -> Result<(), RawSocketError> {
        // SAFETY: `frame` is valid for its length.
        let n = unsafe { libc::send(self.fd, frame.as_ptr().cast(), frame.len(), 0) };
        if n < 0 {
            return Err(io::Error::last_os_error().into());
        }
        Ok(())
    }

    /// Waits up to `timeout` for one frame and copies it into `buf`; `Ok(None)` on timeout
    /// (and on a signal, so the caller can look at its stop flag).
    pub fn recv(&self, buf: &mut [u8], timeout: Duration) -> Result<Option<usize>, RawSocketError> {
        let mut pfd = libc::pollfd {
            fd: self.fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // ppoll, not poll: a wait shorter than a millisecond (the server's 250 us) must wait,
        // not spin.
        let wait = libc::timespec {
            tv_sec: timeout.as_secs().min(i64::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one pollfd, a valid timespec, no signal mask.
        let r = unsafe { libc::ppoll(&mut pfd, 1, &wait, std::ptr::null()) };
        if r < 0 {
            let e = io::Error::last_os_error();
            return if e.kind() == io::ErrorKind::Interrupted {
                Ok(None)
            } else {
                Err(e.into())
            };
        }
        if r == 0 {
            return Ok(None);
        }
        // SAFETY: `buf` is valid for its length.
        let n = unsafe { libc::recv(self.fd, buf.as_mut_ptr().cast(), buf.len(), 0) };
        if n < 0 {
            let e = io::Error::last_os_error();
            return if e.kind() == io::ErrorKind::Interrupted {
                Ok(None)
            } else {
                Err(e.into())
            };
        }
        Ok(Some(n as usize))
    }
}

impl AsRawFd for RawSocket {
    fn as_raw_fd(&self) -> RawFd {
        self.fd
    }
}

impl Drop for RawSocket {
    fn drop(&mut self) {
        // SAFETY: our own descriptor, closed once.
        unsafe { libc::close(self.fd) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interface_names_are_checked_as_the_kernel_takes_them() {
        for good in ["eth0", "fxa12345a", "a"] {
            assert!(check_interface_name(good).is_ok(), "{good}");
        }
        for bad in ["", "a/b", "has space", "sixteen_chars_xx"] {
            let e = check_interface_name(bad).unwrap_err();
            assert!(e.to_string().contains("1 to 15 bytes"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_missing_interface_is_named() {
        match RawSocket::open("fxa-nonexist0") {
            Err(RawSocketError::Interface { name, .. }) => assert_eq!(name, "fxa-nonexist0"),
            Err(RawSocketError::Permission(e)) => eprintln!("SKIPPED (not root): {e}"),
            other => panic!("{other:?}"),
        }
    }
}
