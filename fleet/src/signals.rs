//! Stop signals and child processes for a supervisor (`knowmesh launch`,
//! `knowmesh bench`).
//!
//! A supervisor must pass SIGTERM, SIGINT and SIGHUP on to its children
//! and wait for them, rather than die at once and leave them running; and
//! a child must not outlive a supervisor killed by a signal it cannot
//! catch (SIGKILL). [`receive_stop_signals`] does the first, on a thread
//! of its own; [`tie_to_this_process`] the second, for each child, and
//! [`spawn_tied`] spawns one so, from the main thread.

use std::io;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command};

/// The signals that ask a supervisor to stop: what `kill`, `timeout`, a
/// CI job's cancel or a process manager send (SIGTERM), Ctrl-C (SIGINT),
/// and a closed terminal (SIGHUP).
pub const STOP_SIGNALS: [libc::c_int; 3] = [libc::SIGTERM, libc::SIGINT, libc::SIGHUP];

fn stop_set() -> libc::sigset_t {
    // SAFETY: sigemptyset and sigaddset only write the set they are given,
    // which is initialised by sigemptyset before it is read.
    unsafe {
        let mut set = std::mem::zeroed::<libc::sigset_t>();
        libc::sigemptyset(&mut set);
        for sig in STOP_SIGNALS {
            libc::sigaddset(&mut set, sig);
        }
        set
    }
}

/// Blocks [`STOP_SIGNALS`] in this thread, and so in every thread spawned
/// from it afterwards, and hands each one that arrives to `on_signal`, on
/// a thread of its own (`sigwait`). Call it before any other thread is
/// spawned: a thread that does not block them would take their default
/// action, which ends the whole process at once.
///
/// Children do not inherit the mask: the standard library empties it
/// between fork and exec (and [`tie_to_this_process`] does too).
pub fn receive_stop_signals(
    mut on_signal: impl FnMut(libc::c_int) + Send + 'static,
) -> io::Result<()> {
    let set = stop_set();
    // SAFETY: a valid, initialised set; no old mask is asked for.
    let rc = unsafe { libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) };
    if rc != 0 {
        return Err(io::Error::from_raw_os_error(rc));
    }
    std::thread::Builder::new()
        .name("stop-signals".into())
        .stack_size(64 * 1024)
        .spawn(move || loop {
            let mut sig: libc::c_int = 0;
            // SAFETY: a valid set, blocked in every thread; `sig` is ours.
            if unsafe { libc::sigwait(&set, &mut sig) } == 0 {
                on_signal(sig);
            }
        })?;
    Ok(())
}

/// Makes the child that `cmd` spawns die with this process:
/// - it gets `death_signal` when this process ends, however it ends,
///   SIGKILL included (Linux's `PR_SET_PDEATHSIG`). Linux sends it when
///   the *thread* that spawned the child ends, so spawn from a thread that
///   lives as long as the process (the main thread);
/// - it runs in a process group of its own, so that a terminal's Ctrl-C,
///   or `timeout` signalling its whole group, reaches the supervisor only,
///   which then stops its children in order (agents before the routers
///   they talk through) instead of all at once.
pub fn tie_to_this_process(cmd: &mut Command, death_signal: libc::c_int) {
    cmd.process_group(0);
    let parent = std::process::id() as libc::pid_t;
    let set = stop_set();
    // SAFETY: the closure runs between fork and exec, and makes only
    // async-signal-safe calls (prctl, getppid, sigprocmask); it allocates
    // nothing (the error is a raw OS error).
    unsafe {
        cmd.pre_exec(move || {
            #[cfg(target_os = "linux")]
            {
                if libc::prctl(libc::PR_SET_PDEATHSIG, death_signal as libc::c_ulong) != 0 {
                    return Err(io::Error::last_os_error());
                }
                // The parent may have died before prctl took effect: then
                // no signal would ever come, so do not start at all.
                if libc::getppid() != parent {
                    return Err(io::Error::from_raw_os_error(libc::ESRCH));
                }
            }
            #[cfg(not(target_os = "linux"))]
            let _ = (parent, death_signal);
            libc::sigprocmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
            Ok(())
        });
    }
}

/// Spawns `cmd` [tied to this process](tie_to_this_process), getting
/// `death_signal` when it ends. Refused (`ErrorKind::Unsupported`) from a
/// thread other than the main one, whose end would send the death signal
/// while this process still runs.
pub fn spawn_tied(cmd: &mut Command, death_signal: libc::c_int) -> io::Result<Child> {
    if !on_main_thread() {
        return Err(io::Error::new(
            io::ErrorKind::Unsupported,
            "a tied child must be spawned from the main thread (its death signal \
             comes when the spawning thread ends)",
        ));
    }
    tie_to_this_process(cmd, death_signal);
    cmd.spawn()
}

/// Whether this is the process's main thread (Linux: its thread id is the
/// process id); true elsewhere, where no death signal is set.
pub fn on_main_thread() -> bool {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: gettid(2) takes no arguments and cannot fail.
        let tid = unsafe { libc::syscall(libc::SYS_gettid) };
        tid == std::process::id() as libc::c_long
    }
    #[cfg(not(target_os = "linux"))]
    {
        true
    }
}

/// Sends `sig` to process `pid` (a child of ours).
pub fn send(pid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) on a pid; no memory is involved.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

/// `SIGTERM`, `SIGINT`, ... for messages.
pub fn name(sig: libc::c_int) -> String {
    match sig {
        libc::SIGTERM => "SIGTERM".into(),
        libc::SIGINT => "SIGINT".into(),
        libc::SIGHUP => "SIGHUP".into(),
        libc::SIGKILL => "SIGKILL".into(),
        other => format!("signal {other}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tied_children_come_from_the_main_thread_only() {
        // The test harness runs tests on threads of its own.
        assert!(!on_main_thread());
        let e = spawn_tied(&mut Command::new("true"), libc::SIGKILL).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::Unsupported, "{e}");
        assert!(std::thread::spawn(on_main_thread).join().is_ok_and(|m| !m));
    }

    #[test]
    fn stop_signals_are_named() {
        let names: Vec<String> = STOP_SIGNALS.iter().map(|&s| name(s)).collect();
        assert_eq!(names, ["SIGTERM", "SIGINT", "SIGHUP"]);
    }
}
