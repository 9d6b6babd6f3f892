//! `firmware-sim serve`: a simulated car on a Unix socket, that `pacoh status`, `flash` and `pull-logs`
//! (and any program speaking the protocol) talk to as they would to the car's serial port.
//!
//! One client at a time; when it disconnects the next one is accepted, and the car keeps its flash, log and
//! episode counter in between (like a car whose cable is unplugged). Episodes advance between reads, as fast
//! as the arithmetic goes, or at the plant's control rate with `realtime`.

use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

use crate::vmcu::VirtualMcu;

/// Server options.
#[derive(Clone, Copy, Debug, Default)]
pub struct ServeOptions {
    /// Pace episodes at the plant's control period instead of running them flat out.
    pub realtime: bool,
    /// Stop after this many clients have disconnected (`None`: serve until stopped).
    pub max_clients: Option<usize>,
}

/// Binds `path`: a stale socket there (nobody listening) is replaced; a live one (another simulated car,
/// with its un-pulled log) and any other file are refused.
pub fn bind(path: &Path) -> Result<UnixListener> {
    use std::os::unix::fs::FileTypeExt;
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if meta.file_type().is_socket() {
            if std::os::unix::net::UnixStream::connect(path).is_ok() {
                bail!(
                    "a simulated car is already serving on {}; stop it first (or use another --port)",
                    path.display()
                );
            }
            std::fs::remove_file(path)
                .with_context(|| format!("cannot remove the stale socket {}", path.display()))?;
        } else {
            bail!(
                "{} exists and is not a socket; refusing to replace it",
                path.display()
            );
        }
    }
    UnixListener::bind(path).with_context(|| format!("cannot listen on {}", path.display()))
}

/// Serves `mcu` on `listener` until `stop` is set or the client limit is reached.
pub fn serve(
    listener: &UnixListener,
    mcu: &mut VirtualMcu,
    opts: ServeOptions,
    stop: &AtomicBool,
) -> Result<()> {
    listener.set_nonblocking(true)?;
    let mut served = 0usize;
    while !stop.load(Ordering::Relaxed) {
        if opts.max_clients.is_some_and(|m| served >= m) {
            break;
        }
        match listener.accept() {
            Ok((stream, _)) => {
                session(stream, mcu, opts, stop)?;
                served += 1;
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                // Nobody connected: the car keeps driving.
                if !step(mcu, opts) {
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// Advances a running episode by one control period (paced in real time if asked).
fn step(mcu: &mut VirtualMcu, opts: ServeOptions) -> bool {
    let t0 = Instant::now();
    let ran = mcu.tick();
    if ran && opts.realtime {
        let dt = Duration::from_secs_f64(mcu.plant().dt());
        if let Some(rest) = dt.checked_sub(t0.elapsed()) {
            std::thread::sleep(rest);
        }
    }
    ran
}

fn session(
    mut stream: UnixStream,
    mcu: &mut VirtualMcu,
    opts: ServeOptions,
    stop: &AtomicBool,
) -> Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_millis(1)))?;
    let mut buf = [0u8; 4096];
    let mut out = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        match stream.read(&mut buf) {
            Ok(0) => return Ok(()), // disconnected
            Ok(n) => {
                mcu.receive(&buf[..n], &mut out);
                if !out.is_empty() {
                    if stream.write_all(&out).is_err() {
                        return Ok(());
                    }
                    out.clear();
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                step(mcu, opts);
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(_) => return Ok(()),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_live_socket_is_refused_and_a_stale_one_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let sock = dir.path().join("car.sock");
        let live = bind(&sock).unwrap();
        let e = bind(&sock).unwrap_err().to_string();
        assert!(e.contains("already serving"), "{e}");
        // The first server still owns its socket: a client reaches it.
        assert!(std::os::unix::net::UnixStream::connect(&sock).is_ok());
        drop(live);
        // Nobody listens any more (the file stays behind): a new server may take it.
        assert!(sock.exists());
        let again = bind(&sock).unwrap();
        drop(again);
        std::fs::write(dir.path().join("file"), "x").unwrap();
        assert!(bind(&dir.path().join("file")).is_err());
    }
}
