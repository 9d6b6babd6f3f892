//! Golden-test probes shared by the firmware and the host: a fixed, reproducible list of inputs and the one
//! text format in which a firmware reports predictions (exact `f32` bit patterns in hex).
//!
//! The firmware runs its ensemble on `probe_input(k)` for `k = 0..n` and prints one [`write_report`] line per
//! probe; the host computes the same predictions with the x86 build of this crate and compares the parsed
//! bits ([`parse_report`]) for equality.

use core::fmt::Write;

use crate::model::arch::MAX_DIM;
use crate::model::ensemble::Prediction;

/// Fills `out` with the `k`-th probe input: values in `[-2, 2)` with 24-bit resolution (exact in `f32`).
///
/// ```
/// let mut a = [0.0f32; 8];
/// pacoh_core::device::probe::probe_input(3, &mut a);
/// assert!(a.iter().all(|v| (-2.0..2.0).contains(v)));
/// let mut b = [0.0f32; 8];
/// pacoh_core::device::probe::probe_input(3, &mut b);
/// assert_eq!(a, b);
/// ```
pub fn probe_input(k: u32, out: &mut [f32]) {
    let mut s = k.wrapping_mul(0x9E37_79B9) ^ 0x2545_F491;
    for v in out {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        *v = (s >> 8) as f32 * (4.0 / 16_777_216.0) - 2.0;
    }
}

/// Writes `P <k> m <hex…> s <hex…> a <hex…|->`: the mean, epistemic std and aleatoric std bit patterns.
pub fn write_report<W: Write, const OUT: usize>(
    w: &mut W,
    k: u32,
    p: &Prediction<OUT>,
) -> core::fmt::Result {
    write!(w, "P {k} m")?;
    for v in &p.mean {
        write!(w, " {:08x}", v.to_bits())?;
    }
    write!(w, " s")?;
    for v in &p.epistemic_std {
        write!(w, " {:08x}", v.to_bits())?;
    }
    write!(w, " a")?;
    match &p.aleatoric_std {
        Some(a) => {
            for v in a {
                write!(w, " {:08x}", v.to_bits())?;
            }
        }
        None => write!(w, " -")?,
    }
    Ok(())
}

/// Bit patterns of one report line.
pub type Bits = heapless::Vec<u32, MAX_DIM>;

/// One parsed report line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Report {
    /// Probe index.
    pub k: u32,
    /// Mean bits.
    pub mean: Bits,
    /// Epistemic std bits.
    pub epistemic_std: Bits,
    /// Aleatoric std bits, if reported.
    pub aleatoric_std: Option<Bits>,
}

impl<const OUT: usize> From<(u32, &Prediction<OUT>)> for Report {
    fn from((k, p): (u32, &Prediction<OUT>)) -> Self {
        let bits = |v: &[f32; OUT]| v.iter().map(|x| x.to_bits()).collect::<Bits>();
        Report {
            k,
            mean: bits(&p.mean),
            epistemic_std: bits(&p.epistemic_std),
            aleatoric_std: p.aleatoric_std.as_ref().map(bits),
        }
    }
}

/// Parses a line written by [`write_report`]; `None` if it is not one.
pub fn parse_report(line: &str) -> Option<Report> {
    let mut t = line.split_ascii_whitespace();
    if t.next()? != "P" {
        return None;
    }
    let k = t.next()?.parse().ok()?;
    if t.next()? != "m" {
        return None;
    }
    let mut mean = Bits::new();
    let mut std = Bits::new();
    let mut ale = Bits::new();
    let mut section = 0;
    let mut no_aleatoric = false;
    for tok in t {
        match (section, tok) {
            (0, "s") => section = 1,
            (1, "a") => section = 2,
            (2, "-") if ale.is_empty() => no_aleatoric = true,
            (_, hex) if !no_aleatoric => {
                let v = u32::from_str_radix(hex, 16).ok()?;
                [&mut mean, &mut std, &mut ale]
                    .get_mut(section)?
                    .push(v)
                    .ok()?;
            }
            _ => return None,
        }
    }
    let complete =
        section == 2 && mean.len() == std.len() && (no_aleatoric || ale.len() == mean.len());
    complete.then_some(Report {
        k,
        mean,
        epistemic_std: std,
        aleatoric_std: (!no_aleatoric).then_some(ale),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_round_trips() {
        let p = Prediction::<2> {
            mean: [1.0, -0.5],
            epistemic_std: [0.25, f32::MIN_POSITIVE],
            aleatoric_std: None,
        };
        let mut s = heapless::String::<256>::new();
        write_report(&mut s, 7, &p).unwrap();
        assert_eq!(
            s.as_str(),
            "P 7 m 3f800000 bf000000 s 3e800000 00800000 a -"
        );
        assert_eq!(parse_report(&s), Some(Report::from((7, &p))));
        let q = Prediction {
            aleatoric_std: Some([2.0, 3.0]),
            ..p
        };
        s.clear();
        write_report(&mut s, 8, &q).unwrap();
        assert_eq!(parse_report(&s), Some(Report::from((8, &q))));
        assert_eq!(parse_report("P 1 m 3f800000 s"), None);
        assert_eq!(parse_report("P 1 m 3f800000 s 1 2 a -"), None);
        assert_eq!(parse_report("hello"), None);
    }
}
