//! The log file: what the host stores when it pulls a car's transition log (`pacoh pull-logs`), and what
//! `firmware-sim collect` writes; `pacoh meta-train`/`adapt` read it as a transition dataset.
//!
//! ```text
//! file = b"PCOHLOG1" ++ frame(Header) ++ frame(Record)* ++ frame(End)
//! frame = the serial link's frame (COBS(postcard ++ CRC-32C) ++ 0x00), sequence number 0
//! ```
//!
//! Every entry carries its own CRC, and the [`LogEntry::End`] entry repeats the number of records and the
//! sequence-number gaps, so a file cut short, a flipped bit, or a record dropped or repeated on the way is an
//! error naming the entry, never a silently shorter dataset. Records keep the car's sequence numbers; gaps the
//! host saw while pulling (records lost to the ring's overflow) are listed in the end entry.

use serde::{Deserialize, Serialize};

use crate::link::log::Transition;

/// The file's first eight bytes.
pub const LOG_MAGIC: [u8; 8] = *b"PCOHLOG1";

/// Longest plant or task name stored.
pub const MAX_NAME: usize = 48;

/// What the log is of.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogHeader {
    /// Plant (`car`, `pendulum`, ...).
    pub plant: heapless::String<MAX_NAME>,
    /// Task or setting name (the dataset's task label).
    pub task: heapless::String<MAX_NAME>,
    /// Observation dimension of every record.
    pub obs_dim: u8,
    /// Action dimension of every record.
    pub action_dim: u8,
    /// Control period in seconds.
    pub dt: f32,
}

/// One entry of the file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(clippy::large_enum_variant)]
pub enum LogEntry {
    /// First entry.
    Header(LogHeader),
    /// A transition, in sequence-number order.
    Record(Transition),
    /// Last entry.
    End {
        /// Records in the file.
        records: u32,
        /// Records missing between the first and the last sequence number (lost on the car to overflow
        /// before they were pulled).
        missing: u32,
    },
}

#[cfg(feature = "std")]
pub use io::{LogFile, read_log, write_log};

#[cfg(feature = "std")]
mod io {
    use std::io::{Read, Write};

    use super::{LOG_MAGIC, LogEntry, LogHeader};
    use crate::link::log::Transition;
    use crate::link::protocol::{FrameReader, MAX_FRAME, MAX_WIRE, decode_frame, encode_frame};

    /// A log file's contents.
    #[derive(Clone, Debug, PartialEq)]
    pub struct LogFile {
        /// Its header.
        pub header: LogHeader,
        /// Its records, in sequence-number order.
        pub records: Vec<Transition>,
        /// Records missing (sequence-number gaps).
        pub missing: u32,
    }

    fn err(msg: String) -> std::io::Error {
        std::io::Error::new(std::io::ErrorKind::InvalidData, msg)
    }

    /// Writes a log file. Records must have increasing sequence numbers and the header's dimensions; the
    /// gaps between their sequence numbers are counted into the end entry.
    pub fn write_log<W: Write>(
        w: &mut W,
        header: &LogHeader,
        records: &[Transition],
    ) -> std::io::Result<()> {
        let mut scratch = vec![0u8; MAX_FRAME];
        let mut wire = vec![0u8; MAX_WIRE];
        let mut put = |w: &mut W, e: &LogEntry| -> std::io::Result<()> {
            let n = encode_frame(0, e, &mut scratch, &mut wire).map_err(|e| err(e.to_string()))?;
            w.write_all(wire.get(..n).unwrap_or_default())
        };
        w.write_all(&LOG_MAGIC)?;
        put(w, &LogEntry::Header(header.clone()))?;
        let mut missing = 0u32;
        let mut prev: Option<&Transition> = None;
        for r in records {
            check_dims(header, r).map_err(err)?;
            if let Some(p) = prev.replace(r) {
                if r.seq <= p.seq {
                    return Err(err(format!(
                        "records out of order: sequence number {} after {}",
                        r.seq, p.seq
                    )));
                }
                missing += r.seq - p.seq - 1;
            }
            put(w, &LogEntry::Record(r.clone()))?;
        }
        put(
            w,
            &LogEntry::End {
                records: records.len() as u32,
                missing,
            },
        )?;
        w.flush()
    }

    fn check_dims(h: &LogHeader, r: &Transition) -> Result<(), String> {
        if r.obs.len() != usize::from(h.obs_dim)
            || r.next_obs.len() != usize::from(h.obs_dim)
            || r.action.len() != usize::from(h.action_dim)
        {
            return Err(format!(
                "record {} has {}/{} observation and {} action values, the log declares {} and {}",
                r.seq,
                r.obs.len(),
                r.next_obs.len(),
                r.action.len(),
                h.obs_dim,
                h.action_dim
            ));
        }
        if r.obs
            .iter()
            .chain(&r.next_obs)
            .chain(&r.action)
            .any(|v| !v.is_finite())
        {
            return Err(format!("record {} holds a non-finite value", r.seq));
        }
        Ok(())
    }

    /// Reads and checks a whole log file.
    pub fn read_log<R: Read>(r: &mut R) -> std::io::Result<LogFile> {
        let mut bytes = Vec::new();
        r.read_to_end(&mut bytes)?;
        let body = bytes
            .strip_prefix(&LOG_MAGIC[..])
            .ok_or_else(|| err("not a PACOH log file (bad magic)".into()))?;
        let mut reader = FrameReader::new();
        let mut header = None;
        let mut records: Vec<Transition> = Vec::new();
        let mut end = None;
        let mut index = 0usize;
        let mut missing = 0u32;
        for &b in body {
            let Some(frame) = reader.push(b) else {
                continue;
            };
            let frame = frame.map_err(|e| err(format!("entry {index}: {e}")))?;
            let (_, entry): (u32, LogEntry) =
                decode_frame(frame).map_err(|e| err(format!("entry {index}: {e}")))?;
            if end.is_some() {
                return Err(err(format!("entry {index} follows the end entry")));
            }
            match (entry, &header) {
                (LogEntry::Header(h), None) => header = Some(h),
                (LogEntry::Header(_), Some(_)) => {
                    return Err(err(format!("entry {index}: a second header")));
                }
                (_, None) => return Err(err("the first entry is not the header".into())),
                (LogEntry::Record(t), Some(h)) => {
                    check_dims(h, &t).map_err(|e| err(format!("entry {index}: {e}")))?;
                    if let Some(p) = records.last() {
                        if t.seq <= p.seq {
                            return Err(err(format!(
                                "entry {index}: sequence number {} after {} (duplicated or reordered)",
                                t.seq, p.seq
                            )));
                        }
                        missing += t.seq - p.seq - 1;
                    }
                    records.push(t);
                }
                (
                    LogEntry::End {
                        records: n,
                        missing: m,
                    },
                    Some(_),
                ) => end = Some((n, m)),
            }
            index += 1;
        }
        if reader.pending() > 0 {
            return Err(err(format!(
                "truncated: the file ends inside entry {index} ({} bytes of it; the last complete entry is {})",
                reader.pending(),
                index.saturating_sub(1)
            )));
        }
        let header = header.ok_or_else(|| err("empty log file".into()))?;
        let (n, m) = end.ok_or_else(|| err(format!("log file truncated after {index} entries")))?;
        if n as usize != records.len() || m != missing {
            return Err(err(format!(
                "end entry says {n} records ({m} missing), the file holds {} ({missing} missing)",
                records.len()
            )));
        }
        Ok(LogFile {
            header,
            records,
            missing,
        })
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;

    fn sample() -> (LogHeader, Vec<Transition>) {
        let h = LogHeader {
            plant: "car".try_into().unwrap(),
            task: "slick-grippy-200g-fast".try_into().unwrap(),
            obs_dim: 2,
            action_dim: 1,
            dt: 1.0 / 30.0,
        };
        let recs = [0u32, 1, 2, 5, 6]
            .iter()
            .map(|&s| {
                let mut t = Transition::new(
                    0,
                    s,
                    &[s as f32, 1.0],
                    &[0.5],
                    &[s as f32 + 1.0, 1.0],
                    s == 6,
                )
                .unwrap();
                t.seq = s;
                t
            })
            .collect();
        (h, recs)
    }

    #[test]
    fn round_trip_counts_gaps() {
        let (h, recs) = sample();
        let mut buf = Vec::new();
        write_log(&mut buf, &h, &recs).unwrap();
        let f = read_log(&mut &buf[..]).unwrap();
        assert_eq!(f.header, h);
        assert_eq!(f.records, recs);
        assert_eq!(f.missing, 2);
    }

    #[test]
    fn damage_is_an_error() {
        let (h, recs) = sample();
        let mut buf = Vec::new();
        write_log(&mut buf, &h, &recs).unwrap();
        // Cut anywhere: an error, never a shorter dataset; cut inside a frame, it says so.
        let ends: Vec<usize> = (0..buf.len()).filter(|&i| buf[i] == 0).collect();
        for cut in 0..buf.len() {
            let e = read_log(&mut &buf[..cut]).unwrap_err().to_string();
            if cut > 8 && !ends.contains(&(cut - 1)) {
                assert!(e.contains("truncated"), "cut at {cut}: {e}");
            }
        }
        // Bytes after the end entry.
        let mut tail = buf.clone();
        tail.extend_from_slice(&[1, 2, 3]);
        assert!(read_log(&mut &tail[..]).is_err());
        // Any flipped byte after the magic.
        for i in 8..buf.len() {
            let mut d = buf.clone();
            d[i] ^= 0x21;
            assert!(read_log(&mut &d[..]).is_err(), "byte {i}");
        }
        // A record repeated.
        let mut dup = recs.clone();
        dup.insert(2, recs[1].clone());
        assert!(write_log(&mut Vec::new(), &h, &dup).is_err());
    }
}
