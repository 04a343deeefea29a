//! UDP with kernel receive timestamps (`SO_TIMESTAMPNS`): the arrival instant of a datagram is
//! taken by the kernel, so a late wake-up of the process does not enter T2 or T4.

use std::io;
use std::net::{SocketAddr, SocketAddrV4, SocketAddrV6, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

/// A received datagram.
#[derive(Debug, Clone, Copy)]
pub struct Datagram {
    /// Bytes the datagram had (may exceed the buffer: see [`Datagram::truncated`]).
    pub len: usize,
    /// Sender.
    pub from: SocketAddr,
    /// Kernel arrival time on the host clock (Unix ns).
    pub host_rx_ns: i64,
    /// The datagram did not fit the buffer.
    pub truncated: bool,
}

/// A bound UDP socket with receive timestamps switched on.
pub struct StampedSocket {
    socket: UdpSocket,
}

impl StampedSocket {
    /// Binds `addr` and enables `SO_TIMESTAMPNS`.
    pub fn bind(addr: SocketAddr) -> io::Result<Self> {
        let socket = UdpSocket::bind(addr)?;
        let on: libc::c_int = 1;
        // SAFETY: valid fd, option value points to a c_int of the given size.
        let r = unsafe {
            libc::setsockopt(
                socket.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_TIMESTAMPNS,
                (&on as *const libc::c_int).cast(),
                size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        if r != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(Self { socket })
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Sends `data` to `to`.
    pub fn send_to(&self, data: &[u8], to: SocketAddr) -> io::Result<()> {
        let n = self.socket.send_to(data, to)?;
        if n != data.len() {
            return Err(io::Error::new(io::ErrorKind::WriteZero, "short UDP send"));
        }
        Ok(())
    }

    /// Waits up to `timeout` (at least 1 µs) for a datagram; `Ok(None)` when none came or a
    /// signal interrupted the wait.
    pub fn recv(&self, buf: &mut [u8], timeout: Duration) -> io::Result<Option<Datagram>> {
        self.socket.set_read_timeout(Some(timeout.max(Duration::from_micros(1))))?;
        let fd = self.socket.as_raw_fd();
        // SAFETY: all-zero is a valid sockaddr_storage / msghdr.
        let mut addr: libc::sockaddr_storage = unsafe { std::mem::zeroed() };
        let mut iov = libc::iovec { iov_base: buf.as_mut_ptr().cast(), iov_len: buf.len() };
        let mut control = [0u64; 16]; // u64 for cmsg alignment
        let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
        msg.msg_name = (&mut addr as *mut libc::sockaddr_storage).cast();
        msg.msg_namelen = size_of::<libc::sockaddr_storage>() as libc::socklen_t;
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = control.as_mut_ptr().cast();
        msg.msg_controllen = size_of_val(&control) as _;
        // SAFETY: msg points to live buffers of the sizes given. MSG_TRUNC: return the real
        // length, so an oversized datagram is seen as such instead of silently cut.
        let n = unsafe { libc::recvmsg(fd, &mut msg, libc::MSG_TRUNC) };
        if n < 0 {
            let e = io::Error::last_os_error();
            return match e.kind() {
                io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted => Ok(None),
                _ => Err(e),
            };
        }
        let mut host_rx_ns = None;
        // SAFETY: walking the control messages the kernel wrote into `control`.
        unsafe {
            let mut cmsg = libc::CMSG_FIRSTHDR(&msg);
            while !cmsg.is_null() {
                if (*cmsg).cmsg_level == libc::SOL_SOCKET && (*cmsg).cmsg_type == libc::SCM_TIMESTAMPNS {
                    let ts: libc::timespec = std::ptr::read_unaligned(libc::CMSG_DATA(cmsg).cast());
                    host_rx_ns = Some(ts.tv_sec * 1_000_000_000 + ts.tv_nsec);
                }
                cmsg = libc::CMSG_NXTHDR(&msg, cmsg);
            }
        }
        let from = sockaddr_to_std(&addr).ok_or_else(|| io::Error::new(io::ErrorKind::InvalidData, "unknown address family"))?;
        let len = n as usize;
        Ok(Some(Datagram {
            len,
            from,
            host_rx_ns: host_rx_ns.unwrap_or_else(crate::soft_clock::host_now_ns),
            truncated: len > buf.len() || msg.msg_flags & libc::MSG_TRUNC != 0,
        }))
    }
}

fn sockaddr_to_std(addr: &libc::sockaddr_storage) -> Option<SocketAddr> {
    match addr.ss_family as libc::c_int {
        libc::AF_INET => {
            // SAFETY: the family says this is a sockaddr_in.
            let a: libc::sockaddr_in = unsafe { std::ptr::read((addr as *const libc::sockaddr_storage).cast()) };
            Some(SocketAddr::V4(SocketAddrV4::new(u32::from_be(a.sin_addr.s_addr).into(), u16::from_be(a.sin_port))))
        }
        libc::AF_INET6 => {
            // SAFETY: the family says this is a sockaddr_in6.
            let a: libc::sockaddr_in6 = unsafe { std::ptr::read((addr as *const libc::sockaddr_storage).cast()) };
            Some(SocketAddr::V6(SocketAddrV6::new(
                a.sin6_addr.s6_addr.into(),
                u16::from_be(a.sin6_port),
                a.sin6_flowinfo,
                a.sin6_scope_id,
            )))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagrams_carry_kernel_stamps_and_oversize_is_flagged() {
        let a = StampedSocket::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let b = StampedSocket::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let before = crate::soft_clock::host_now_ns();
        b.send_to(&[7u8; 100], a.local_addr().unwrap()).unwrap();
        let mut buf = [0u8; 64];
        let d = a.recv(&mut buf, Duration::from_secs(2)).unwrap().expect("a datagram");
        assert_eq!((d.len, d.truncated, d.from), (100, true, b.local_addr().unwrap()));
        assert!(d.host_rx_ns >= before && d.host_rx_ns - before < 1_000_000_000);
        assert!(a.recv(&mut buf, Duration::from_millis(10)).unwrap().is_none());
    }
}
