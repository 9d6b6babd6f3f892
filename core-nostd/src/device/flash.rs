//! Two model slots (A/B) in flash, and the boot rule that makes flashing fail-safe.
//!
//! ```text
//! slot (SLOT_LEN bytes) = image bytes … erased (0xFF) … | trailer (16 bytes, the slot's last)
//! trailer = b"SLT1" | generation u32 LE | image length u32 LE | CRC-32C of the 12 bytes before, LE
//! ```
//!
//! - A new image always goes to the slot that is **not** running: erase it, program the chunks, and only
//!   after the whole image has arrived, matches its announced CRC and validates, program its trailer with a
//!   generation one above every other slot's. Until that last write the slot has no valid trailer.
//! - Boot picks the valid slot with the highest generation; a slot is valid when its trailer checks and its
//!   image decodes ([`crate::ModelImage::parse`], and the firmware's architecture if one is required). If the
//!   newest slot fails (corrupted since), the other one boots.
//!
//! So power lost at any point of a flash leaves the previous image bootable: before the trailer write the new
//! slot is invalid; a torn trailer fails its CRC; after it, the new image is complete and checked.
//!
//! [`Flash`] abstracts the memory: [`RamFlash`] emulates NOR flash (erase sets bytes to `0xFF`, programming can
//! only clear bits) for the virtual MCU and tests; the firmware implements it over its flash controller.

use crate::image::error::ImageError;
use crate::image::format::{IMAGE_CRC, ModelImage};
use crate::link::protocol::SlotStatus;
use crate::model::arch::Arch;

/// Bytes of the slot trailer.
pub const TRAILER_LEN: usize = 16;
/// Trailer magic.
pub const TRAILER_MAGIC: [u8; 4] = *b"SLT1";

/// One of the two slots.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Slot {
    /// Slot A (index 0).
    A,
    /// Slot B (index 1).
    B,
}

impl Slot {
    /// Both slots.
    pub const ALL: [Slot; 2] = [Slot::A, Slot::B];

    /// 0 for A, 1 for B.
    pub const fn index(self) -> usize {
        match self {
            Slot::A => 0,
            Slot::B => 1,
        }
    }

    /// The other slot.
    pub const fn other(self) -> Slot {
        match self {
            Slot::A => Slot::B,
            Slot::B => Slot::A,
        }
    }
}

/// A flash operation failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FlashError {
    /// Outside the slot.
    OutOfRange,
    /// Programming would have to set bits (the area was not erased).
    NotErased,
    /// The device lost power during the operation (fault injection).
    PowerLoss,
}

impl core::fmt::Display for FlashError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            FlashError::OutOfRange => "flash access outside the slot",
            FlashError::NotErased => "flash programmed without erase",
            FlashError::PowerLoss => "power lost during a flash operation",
        })
    }
}

impl core::error::Error for FlashError {}

/// Flash memory with two equal slots.
pub trait Flash {
    /// Bytes per slot (image + trailer).
    fn slot_len(&self) -> usize;
    /// The slot's bytes.
    fn slot(&self, slot: Slot) -> &[u8];
    /// Sets every byte of the slot to `0xFF`.
    fn erase(&mut self, slot: Slot) -> Result<(), FlashError>;
    /// Programs `data` at `offset` of the slot (NOR semantics: can only clear bits).
    fn program(&mut self, slot: Slot, offset: usize, data: &[u8]) -> Result<(), FlashError>;
}

/// The trailer a valid slot ends with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Trailer {
    /// Generation (higher = newer).
    pub generation: u32,
    /// Image length.
    pub len: u32,
}

impl Trailer {
    /// Its 16 bytes.
    pub fn to_bytes(&self) -> [u8; TRAILER_LEN] {
        let (g, l) = (self.generation.to_le_bytes(), self.len.to_le_bytes());
        let head = TRAILER_MAGIC.iter().chain(&g).chain(&l);
        let mut b = [0u8; TRAILER_LEN];
        b.iter_mut().zip(head).for_each(|(d, s)| *d = *s);
        let crc = IMAGE_CRC.checksum(b.get(..12).unwrap_or_default());
        b.iter_mut()
            .skip(12)
            .zip(crc.to_le_bytes())
            .for_each(|(d, s)| *d = s);
        b
    }

    /// Reads a trailer; `None` unless magic and CRC check.
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        let word = |i: usize| -> Option<u32> {
            let mut w = [0u8; 4];
            w.copy_from_slice(b.get(i..i + 4)?);
            Some(u32::from_le_bytes(w))
        };
        if b.len() != TRAILER_LEN || b.get(..4)? != TRAILER_MAGIC {
            return None;
        }
        if IMAGE_CRC.checksum(b.get(..12)?) != word(12)? {
            return None;
        }
        Some(Self {
            generation: word(4)?,
            len: word(8)?,
        })
    }
}

/// Bytes of a slot available to an image.
pub fn image_capacity<F: Flash + ?Sized>(flash: &F) -> usize {
    flash.slot_len().saturating_sub(TRAILER_LEN)
}

/// The slot's state: valid (trailer and image check, architecture matches `expected` if given, and `admit`
/// takes the parsed image) or not.
pub fn inspect<F: Flash + ?Sized>(
    flash: &F,
    slot: Slot,
    expected: Option<&Arch>,
    admit: &dyn Fn(&ModelImage<'_>) -> bool,
) -> SlotStatus {
    let bytes = flash.slot(slot);
    let cap = image_capacity(flash);
    let Some(trailer) = bytes.get(cap..).and_then(Trailer::from_bytes) else {
        return SlotStatus::default();
    };
    let Some(image) = bytes.get(..(trailer.len as usize).min(cap)) else {
        return SlotStatus::default();
    };
    if trailer.len as usize > cap {
        return SlotStatus::default();
    }
    let parsed: Result<ModelImage<'_>, ImageError> = match expected {
        Some(arch) => ModelImage::parse_for(image, arch),
        None => ModelImage::parse(image),
    };
    match parsed {
        Ok(img) if admit(&img) => SlotStatus {
            valid: true,
            generation: trailer.generation,
            len: trailer.len,
            crc: img.crc(),
        },
        _ => SlotStatus::default(),
    }
}

/// Boot selection: the valid slot with the highest generation, and both slots' states; a slot whose image
/// `admit` refuses (the device's own checks, [`crate::device::firmware::DeviceConfig::refusal`]) is not valid.
pub fn select_boot<F: Flash + ?Sized>(
    flash: &F,
    expected: Option<&Arch>,
    admit: &dyn Fn(&ModelImage<'_>) -> bool,
) -> (Option<Slot>, [SlotStatus; 2]) {
    let st = [
        inspect(flash, Slot::A, expected, admit),
        inspect(flash, Slot::B, expected, admit),
    ];
    let best = Slot::ALL
        .into_iter()
        .zip(st)
        .filter(|(_, s)| s.valid)
        .max_by_key(|(_, s)| s.generation)
        .map(|(slot, _)| slot);
    (best, st)
}

/// The image bytes of a valid slot.
pub fn image_bytes<F: Flash + ?Sized>(flash: &F, slot: Slot) -> Option<&[u8]> {
    let bytes = flash.slot(slot);
    let trailer = bytes
        .get(image_capacity(flash)..)
        .and_then(Trailer::from_bytes)?;
    bytes.get(..trailer.len as usize)
}

/// Emulated NOR flash in RAM with optional power-loss injection: two slots of equal length, stored in `S`
/// (a `[u8; N]` array on the car side and in tests, a boxed slice on the host for large slots).
#[derive(Clone, Debug)]
pub struct RamFlash<S> {
    slots: [S; 2],
    /// Operations (erase or program) still allowed before the power fails; `None` = never fails.
    pub ops_until_power_loss: Option<u32>,
    /// With power loss: the failing program operation first writes this many of its bytes (a torn write).
    pub torn_bytes: usize,
}

impl<const N: usize> RamFlash<[u8; N]> {
    /// Two erased slots of `N` bytes.
    pub const fn erased() -> Self {
        Self {
            slots: [[0xFF; N]; 2],
            ops_until_power_loss: None,
            torn_bytes: 0,
        }
    }
}

impl<S: AsRef<[u8]> + AsMut<[u8]>> RamFlash<S> {
    /// Flash over the two buffers, erased; `None` if their lengths differ.
    pub fn new(mut a: S, mut b: S) -> Option<Self> {
        if a.as_ref().len() != b.as_ref().len() {
            return None;
        }
        a.as_mut().fill(0xFF);
        b.as_mut().fill(0xFF);
        Some(Self {
            slots: [a, b],
            ops_until_power_loss: None,
            torn_bytes: 0,
        })
    }

    /// Mutable access to a slot's raw bytes (fault injection: flip bits to simulate corruption).
    pub fn raw_mut(&mut self, slot: Slot) -> &mut [u8] {
        let [a, b] = &mut self.slots;
        match slot {
            Slot::A => a.as_mut(),
            Slot::B => b.as_mut(),
        }
    }

    fn power(&mut self) -> Result<(), FlashError> {
        match &mut self.ops_until_power_loss {
            Some(0) => Err(FlashError::PowerLoss),
            Some(n) => {
                *n -= 1;
                Ok(())
            }
            None => Ok(()),
        }
    }
}

impl<S: AsRef<[u8]> + AsMut<[u8]>> Flash for RamFlash<S> {
    fn slot_len(&self) -> usize {
        let [a, _] = &self.slots;
        a.as_ref().len()
    }

    fn slot(&self, slot: Slot) -> &[u8] {
        let [a, b] = &self.slots;
        match slot {
            Slot::A => a.as_ref(),
            Slot::B => b.as_ref(),
        }
    }

    fn erase(&mut self, slot: Slot) -> Result<(), FlashError> {
        self.power()?;
        self.raw_mut(slot).fill(0xFF);
        Ok(())
    }

    fn program(&mut self, slot: Slot, offset: usize, data: &[u8]) -> Result<(), FlashError> {
        if let Err(e) = self.power() {
            // Power fails in the middle of the write: a prefix lands (NOR semantics), the rest does not.
            let torn = self.torn_bytes.min(data.len());
            if let Some(dst) = self
                .raw_mut(slot)
                .get_mut(offset..offset.saturating_add(torn))
            {
                dst.iter_mut().zip(data).for_each(|(d, &s)| *d &= s);
            }
            return Err(e);
        }
        let dst = self
            .raw_mut(slot)
            .get_mut(offset..offset.saturating_add(data.len()))
            .ok_or(FlashError::OutOfRange)?;
        if dst.iter().zip(data).any(|(&d, &s)| d & s != s) {
            return Err(FlashError::NotErased);
        }
        dst.iter_mut().zip(data).for_each(|(d, &s)| *d &= s);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trailer_round_trip_and_damage() {
        let t = Trailer {
            generation: 7,
            len: 1234,
        };
        let b = t.to_bytes();
        assert_eq!(Trailer::from_bytes(&b), Some(t));
        for i in 0..TRAILER_LEN {
            let mut d = b;
            d[i] ^= 0x10;
            assert_eq!(Trailer::from_bytes(&d), None, "byte {i}");
        }
        assert_eq!(Trailer::from_bytes(&[0xFF; TRAILER_LEN]), None);
    }

    #[test]
    fn nor_semantics() {
        let mut f = RamFlash::<[u8; 64]>::erased();
        f.program(Slot::A, 0, &[0x0F]).unwrap();
        assert_eq!(f.program(Slot::A, 0, &[0xF0]), Err(FlashError::NotErased));
        assert_eq!(f.program(Slot::A, 63, &[1, 2]), Err(FlashError::OutOfRange));
        f.erase(Slot::A).unwrap();
        f.program(Slot::A, 0, &[0xF0]).unwrap();
        assert_eq!(f.slot(Slot::A)[0], 0xF0);
        assert_eq!(f.slot(Slot::B)[0], 0xFF);
        f.ops_until_power_loss = Some(1);
        f.erase(Slot::B).unwrap();
        assert_eq!(f.erase(Slot::B), Err(FlashError::PowerLoss));
    }

    #[test]
    fn boxed_slots() {
        let f = RamFlash::new(vec![0u8; 100], vec![0u8; 100]).unwrap();
        assert_eq!(f.slot_len(), 100);
        assert!(f.slot(Slot::B).iter().all(|&b| b == 0xFF));
        assert!(RamFlash::new(vec![0u8; 100], vec![0u8; 99]).is_none());
    }

    #[test]
    fn empty_flash_boots_nothing() {
        let f = RamFlash::<[u8; 256]>::erased();
        let (boot, st) = select_boot(&f, None, &|_| true);
        assert_eq!(boot, None);
        assert!(!st[0].valid && !st[1].valid);
    }
}
