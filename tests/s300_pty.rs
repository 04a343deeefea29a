//! The `s300` scanner source end to end: a pseudo-terminal pair stands in for the RS-422 line;
//! the test writes real telegrams (built from simulated scans) into the master side, with
//! garbage and corrupt telegrams between them, and the scanner process publishes the scans.

mod common;

use std::ffi::CStr;
use std::io::Write;
use std::os::fd::FromRawFd;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use swarm_runtime::{topics, Runtime, PREFIX_ENV, STAGE_CONFIG_ENV};
use swarm_schemas::{LaserScan, StageStatus, MAX_BEAMS};
use swarm_sim::{ScanTruth, Scenario, Simulator};

fn raw_pty() -> (std::fs::File, std::fs::File, String) {
    let (mut master, mut slave) = (0, 0);
    // SAFETY: openpty fills two fds; ttyname returns a static buffer we copy at once.
    unsafe {
        assert_eq!(libc::openpty(&mut master, &mut slave, std::ptr::null_mut(), std::ptr::null(), std::ptr::null()), 0);
        let mut t: libc::termios = std::mem::zeroed();
        libc::tcgetattr(slave, &mut t);
        libc::cfmakeraw(&mut t);
        libc::tcsetattr(slave, libc::TCSANOW, &t);
        let name = CStr::from_ptr(libc::ttyname(slave)).to_string_lossy().to_string();
        (std::fs::File::from_raw_fd(master), std::fs::File::from_raw_fd(slave), name)
    }
}

#[test]
fn telegrams_through_a_pty_become_scans_and_bad_ones_do_not_stop_the_scanner() {
    let prefix = common::unique_prefix("pty");
    let (mut master, _slave, device) = raw_pty();
    let rt = Runtime::new(&prefix, "test-observer").unwrap();
    let scans = rt.subscriber::<LaserScan>(&topics::scan(0, 0)).unwrap();
    let status = rt.subscriber::<StageStatus>(&topics::status("s300")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_swarm"))
        .args(["stage", "scanner", "s300"])
        .env(PREFIX_ENV, &prefix)
        .env(STAGE_CONFIG_ENV, format!("vehicle = 0\nsensor = 0\nsource = \"s300\"\ndevice = \"{device}\"\n"))
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // Wait for the scanner's first heartbeat: then it has the device open.
    let t0 = Instant::now();
    while status.receive_timeout(Duration::from_millis(100)).unwrap().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(10), "scanner did not start");
    }

    let mut sim = Simulator::new(Scenario::livinglab());
    let mut scan = LaserScan::default();
    let mut truth = ScanTruth::default();
    let mut words = [0u16; MAX_BEAMS];
    let mut buf = vec![0u8; swarm_s300::MAX_TELEGRAM];
    let mut sent = Vec::new();
    let mut written_ns = Vec::new();
    let mut written_at = Vec::new();
    // This VM freezes for up to 2.2 s at a time: a freeze between a write and its read is no
    // lateness of the driver's.
    let watch = common::FreezeWatch::start();
    let (mut good, mut received) = (0, Vec::new());
    for k in 0..30u32 {
        sim.scan(0, k as u64, &mut scan, &mut truth);
        let n = swarm_s300::words_of(&scan, &mut words);
        let len = swarm_s300::encode(k, k as u16, &words[..n], &mut buf);
        let mut bytes = buf[..len].to_vec();
        match k % 5 {
            1 => bytes[300] ^= 0x08,                                               // corrupt: CRC fails
            2 => bytes.truncate(500),                                              // cut off
            3 => master.write_all(&[0xDE, 0xAD, 0, 0, 0, 0, 0, 0, 0x12]).unwrap(), // garbage first
            _ => {}
        }
        let (before_ns, before) = (swarm_schemas::host_now_ns(), Instant::now());
        master.write_all(&bytes).unwrap();
        if k % 5 != 1 && k % 5 != 2 {
            good += 1;
            sent.push(words[..n].to_vec());
            written_ns.push(before_ns);
            written_at.push(before);
        }
        std::thread::sleep(Duration::from_millis(25)); // about the S300's rate
        while let Some(s) = scans.receive().unwrap() {
            received.push(*s);
        }
    }
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end && received.len() < good {
        if let Some(s) = scans.receive_timeout(Duration::from_millis(100)).unwrap() {
            received.push(*s);
        }
    }
    // Every good telegram arrives once, in order, also the one right after a truncated telegram
    // (the parser resynchronises inside the bytes the cut one claimed).
    assert_eq!(received.len(), good, "received {} of {good} good telegrams", received.len());
    for (i, r) in received.iter().enumerate() {
        assert_eq!(r.ranges.len(), 541);
        let same = sent[i].iter().zip(r.ranges.iter()).all(|(w, m)| {
            let cm = w & 0x1FFF;
            if cm == swarm_s300::NO_RETURN_CM {
                m.is_infinite()
            } else {
                (cm as f32 / 100.0 - m).abs() < 1e-4
            }
        });
        assert!(same, "published scan {i} is not the {i}th good telegram");
        // Stamped at its first beam: the read that completed it came after the write began, and
        // the telegram is dated back over its 1108 bytes at 500 kBaud and the 30 ms sweep.
        let back_ns = swarm_s300::first_beam_host_ns(0, 1108, 541, 500_000);
        let late_ms = (r.header.stamp.ns - back_ns - written_ns[i]) as f64 / 1e6;
        let frozen = watch.frozen_within(written_at[i], written_at[i] + Duration::from_secs_f64(late_ms.max(0.0) / 1e3 + 0.1));
        let late_running_ms = late_ms - frozen.as_secs_f64() * 1e3;
        assert!(
            late_ms >= 0.0 && late_running_ms < 50.0,
            "scan {i}: stamp + 52.16 ms is {late_ms} ms after the write ({frozen:?} of it frozen)"
        );
    }
    // Still alive and counting the bad ones.
    let mut last = None;
    let t1 = Instant::now();
    while t1.elapsed() < Duration::from_secs(1) {
        if let Some(s) = status.receive_timeout(Duration::from_millis(250)).unwrap() {
            last = Some(*s);
        }
    }
    let st = last.expect("heartbeats continue after bad input");
    assert!(st.counters[1] >= 6, "bad CRCs counted: {:?}", st.counters);
    assert!(st.counters[3] > 0, "skipped bytes counted: {:?}", st.counters);
    assert!(child.try_wait().unwrap().is_none(), "scanner still runs");
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    assert!(child.wait().unwrap().success());
    drop(scans);
    drop(status);
    drop(rt);
    swarm_runtime::cleanup_instance(&prefix).unwrap();
    assert!(common::leftovers(&prefix).is_empty(), "{:?}", common::leftovers(&prefix));
}
