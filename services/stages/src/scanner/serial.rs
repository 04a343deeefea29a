//! The `s300` source: reads the S300's continuous data output from a serial device, parses
//! telegrams (CRC checked, resynchronising after garbage) and publishes one scan per distance
//! telegram. Waits in poll(2) on the device: woken by data, or by the heartbeat period.

use std::os::fd::AsRawFd;
use std::path::Path;
use std::time::Instant;

use swarm_runtime::{Publisher, Stage};
use swarm_s300::{StreamParser, Telegram};
use swarm_schemas::{FleetStamp, LaserScan};

/// Counter slots in [`StageStatus::counters`](swarm_schemas::StageStatus): telegrams, bad CRC,
/// bad headers, skipped bytes, non-distance telegrams.
const COUNTERS: usize = 5;

fn configure(fd: i32, baud: u32) -> std::io::Result<()> {
    let speed = match baud {
        500_000 => libc::B500000,
        115_200 => libc::B115200,
        38_400 => libc::B38400,
        other => return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("unsupported baud rate {other}"))),
    };
    // SAFETY: termios calls on an open fd with a zero-initialised, then filled, struct.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(fd, &mut t) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        libc::cfmakeraw(&mut t);
        t.c_cflag |= libc::CLOCAL | libc::CREAD;
        t.c_cflag &= !(libc::CSTOPB | libc::PARENB | libc::CRTSCTS);
        libc::cfsetispeed(&mut t, speed);
        libc::cfsetospeed(&mut t, speed);
        if libc::tcsetattr(fd, libc::TCSANOW, &t) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn run_s300(
    stage: &mut Stage,
    out: &Publisher<LaserScan>,
    stamper: &mut super::PoseStamper,
    vehicle: u32,
    sensor: u32,
    device: &Path,
    baud: u32,
    error_bound_ms: f64,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let file =
        std::fs::OpenOptions::new().read(true).write(true).open(device).map_err(|e| format!("{}: {e}", device.display()))?;
    let fd = file.as_raw_fd();
    configure(fd, baud).map_err(|e| format!("{}: {e}", device.display()))?;
    let mut parser = StreamParser::new();
    let mut telegram = Box::<Telegram>::default();
    let mut sequence = 0u64;
    // 10 bits per byte on the wire: a telegram's last byte arrived before the bytes behind it.
    let byte_ns = 10.0e9 / baud as f64;
    let mut last_beat = Instant::now();
    let mut clock = swarm_runtime::FleetClock::new(stage.runtime(), (error_bound_ms * 1e6) as i64)?;
    let tracer = stage.tracer(swarm_schemas::TraceStage::Scanner)?;
    stage.heartbeat()?;
    while !stage.termination_requested() {
        let mut pfd = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
        let timeout_ms = swarm_runtime::HEARTBEAT.as_millis() as i32;
        // SAFETY: one valid pollfd.
        let ready = unsafe { libc::poll(&mut pfd, 1, timeout_ms) };
        if ready < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue; // a signal: the loop condition decides
            }
            return Err(e.into());
        }
        if ready > 0 && pfd.revents & libc::POLLIN != 0 {
            let spare = parser.spare();
            // SAFETY: reading into our own buffer of `spare.len()` bytes.
            let n = unsafe { libc::read(fd, spare.as_mut_ptr().cast(), spare.len()) };
            if n > 0 {
                parser.filled(n as usize);
                // The read returned with the last byte there: every telegram in it is dated by
                // the bytes that followed it, so each one gets its own first-beam instant.
                let read_host_ns = swarm_schemas::host_now_ns();
                stage.counters_mut().woken_ns = read_host_ns; // the poll returned with these bytes
                stamper.receive(clock.at(read_host_ns).stamp.ns)?;
                while parser.next(&mut telegram).is_some() {
                    let start = Instant::now();
                    let mut passage = swarm_runtime::Passage::taken(stage.counters_mut());
                    let mut header = swarm_schemas::Header::default();
                    let last_byte_ns = read_host_ns - (parser.buffered() as f64 * byte_ns) as i64;
                    let first_beam = swarm_s300::first_beam_host_ns(last_byte_ns, telegram.bytes, telegram.beams, baud);
                    let stamp: FleetStamp = clock.at(first_beam).stamp;
                    let sent = out.publish_passing(&mut passage, |scan| {
                        telegram.to_laser_scan(scan);
                        scan.header.vehicle_id = vehicle;
                        scan.header.sensor_id = sensor;
                        scan.header.sequence = sequence;
                        scan.header.stamp = stamp;
                        stamper.stamp(&mut scan.header);
                        header = scan.header;
                        true
                    })?;
                    tracer.passed(&header, &passage)?;
                    sequence += 1;
                    let c = stage.counters_mut();
                    c.messages_out += sent as u64;
                    c.processed(start);
                }
            } else if n == 0 || pfd.revents & (libc::POLLHUP | libc::POLLERR) != 0 {
                return Err(format!("{}: device closed", device.display()).into());
            }
        } else if pfd.revents & (libc::POLLHUP | libc::POLLERR) != 0 {
            return Err(format!("{}: device hung up", device.display()).into());
        }
        let pc = parser.counts();
        let c = stage.counters_mut();
        c.messages_in = pc.telegrams;
        c.rejected = pc.bad_crc + pc.bad_header;
        c.counters[..COUNTERS].copy_from_slice(&[pc.telegrams, pc.bad_crc, pc.bad_header, pc.skipped_bytes, pc.other_telegrams]);
        if last_beat.elapsed() >= swarm_runtime::HEARTBEAT {
            last_beat = Instant::now();
            stage.heartbeat()?;
        }
    }
    stage.heartbeat()?;
    Ok(())
}
