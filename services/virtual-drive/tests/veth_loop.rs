//! As root: a veth pair carries an EtherCAT frame from one raw socket to the other, carries
//! nothing else, and is gone after the guard drops (also when the test panics). Not root:
//! skipped with the reason printed.

use flexaxis_virtual_drive::link::{link_exists, require_root, VethPair};
use flexaxis_virtual_drive::raw_socket::{RawSocket, ETHERCAT_ETHERTYPE, MAX_FRAME};
use std::time::{Duration, Instant};

fn ethercat_frame(tag: u8) -> Vec<u8> {
    let mut f = vec![0xff; 6]; // broadcast destination, as EtherCAT masters send
    f.extend_from_slice(&[0x02, 0, 0, 0, 0, tag]);
    f.extend_from_slice(&ETHERCAT_ETHERTYPE.to_be_bytes());
    // EtherCAT header: 14 bytes of datagram, type 1; one BRD of 2 bytes at 0x0000.
    f.extend_from_slice(&(14u16 | 0x1000).to_le_bytes());
    f.extend_from_slice(&[0x07, tag, 0, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0]);
    f.resize(60, 0);
    f
}

#[test]
fn a_frame_crosses_the_pair_and_the_pair_is_removed() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): veth loop: {e}");
        return;
    }
    let names;
    {
        let pair = VethPair::create().expect("veth pair");
        names = (pair.master().to_string(), pair.drive().to_string());
        assert!(link_exists(pair.master()) && link_exists(pair.drive()));
        let master = RawSocket::open(pair.master()).unwrap();
        let drive = RawSocket::open(pair.drive()).unwrap();
        let mut buf = [0u8; MAX_FRAME];
        // Whatever the kernel sends on a new link would show here: with IPv6, ARP and
        // multicast off, and the socket filtering on 0x88A4, nothing but ours may arrive.
        let start = Instant::now();
        let mut seen = 0;
        while start.elapsed() < Duration::from_millis(300) {
            let sent = ethercat_frame(seen as u8);
            master.send(&sent).unwrap();
            let n = drive
                .recv(&mut buf, Duration::from_millis(100))
                .unwrap()
                .expect("the frame arrives");
            assert_eq!(&buf[..n], &sent[..], "what the drive end received");
            drive.send(&buf[..n]).unwrap();
            let n = master
                .recv(&mut buf, Duration::from_millis(100))
                .unwrap()
                .expect("the answer arrives");
            assert_eq!(&buf[..n], &sent[..]);
            seen += 1;
        }
        assert!(seen > 0);
        eprintln!("veth loop: {seen} frames each way in 300 ms over {names:?}");
        // Neither end hears itself.
        assert_eq!(
            master.recv(&mut buf, Duration::from_millis(20)).unwrap(),
            None
        );
        assert_eq!(
            drive.recv(&mut buf, Duration::from_millis(20)).unwrap(),
            None
        );
        // A second pair of this process gets other names.
        let other = VethPair::create().unwrap();
        assert_ne!(other.master(), names.0);
    }
    assert!(
        !link_exists(&names.0) && !link_exists(&names.1),
        "{names:?} left behind"
    );
}

#[test]
fn the_pair_is_removed_when_the_test_panics() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): veth cleanup on panic: {e}");
        return;
    }
    let name = std::sync::Mutex::new(String::new());
    let r = std::panic::catch_unwind(|| {
        let pair = VethPair::create().unwrap();
        *name.lock().unwrap() = pair.master().to_string();
        panic!("on purpose");
    });
    assert!(r.is_err());
    let name = name.into_inner().unwrap();
    assert!(
        !name.is_empty() && !link_exists(&name),
        "{name} left behind"
    );
}
