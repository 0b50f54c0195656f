//! Process states from /proc, allocation-free: the simulated clock asks them while it waits.

/// True while process `pid` exists and is not a zombie (a dead child its parent has not
/// reaped yet is dead for every purpose of the cell). Allocation-free: the simulated clock
/// calls it from the controller's loop.
pub fn process_alive(pid: i32) -> bool {
    !matches!(process_state(pid), Some(b'Z') | Some(b'X') | None)
}

/// True while process `pid` is stopped by a signal (SIGSTOP, SIGTSTP) or a tracer: it does no
/// work until SIGCONT, so the simulated clock goes on without it. Allocation-free.
pub fn process_stopped(pid: i32) -> bool {
    matches!(process_state(pid), Some(b'T') | Some(b't'))
}

/// The state letter of `/proc/<pid>/stat` (`R`, `S`, `T`, `Z`, ...), `None` with no such
/// process. Allocation-free.
fn process_state(pid: i32) -> Option<u8> {
    if pid <= 0 {
        return None;
    }
    // "/proc/<pid>/stat" into a stack buffer.
    let mut path = [0u8; 32];
    let mut len = 0;
    for &b in b"/proc/" {
        path[len] = b;
        len += 1;
    }
    let mut digits = [0u8; 10];
    let (mut n, mut d) = (pid as u32, 0);
    loop {
        digits[d] = b'0' + (n % 10) as u8;
        d += 1;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    for i in (0..d).rev() {
        path[len] = digits[i];
        len += 1;
    }
    for &b in b"/stat\0" {
        path[len] = b;
        len += 1;
    }
    // SAFETY: `path` is NUL-terminated; the fd is closed below.
    let fd = unsafe { libc::open(path.as_ptr().cast(), libc::O_RDONLY | libc::O_CLOEXEC) };
    if fd < 0 {
        return None;
    }
    let mut buf = [0u8; 512];
    // SAFETY: reads at most buf.len() bytes into buf.
    let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
    // SAFETY: fd is ours.
    unsafe { libc::close(fd) };
    if n <= 0 {
        return None;
    }
    let stat = &buf[..n as usize];
    // The state follows the last ')' (the command name may hold anything).
    let close = stat.iter().rposition(|&b| b == b')')?;
    stat[close + 1..]
        .iter()
        .copied()
        .find(|b| !b.is_ascii_whitespace())
}
