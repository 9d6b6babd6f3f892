//! Flash and RAM use of a firmware ELF, read from its section headers (what `size -A` shows), and the
//! address of a symbol, read from its symbol table, so that no binutils are needed.

use anyhow::{Context, Result, bail};

/// Bytes of the firmware by where they live.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sizes {
    /// Code and read-only data in flash (`.vector_table`, `.text`, `.rodata`).
    pub text: u64,
    /// Initialised data: stored in flash, copied to RAM at boot (`.data`).
    pub data: u64,
    /// Zero-initialised and uninitialised RAM (`.bss`, `.uninit`).
    pub bss: u64,
}

impl Sizes {
    /// Flash bytes: text plus the initial values of data.
    pub fn flash(&self) -> u64 {
        self.text + self.data
    }

    /// Static RAM bytes (the stack comes on top).
    pub fn ram(&self) -> u64 {
        self.data + self.bss
    }
}

const SHF_ALLOC: u32 = 0x2;
const SHT_NOBITS: u32 = 8;
/// Start of RAM on the firmware's memory map.
const RAM_START: u32 = 0x2000_0000;

fn u16_at(b: &[u8], at: usize) -> Result<u16> {
    Ok(u16::from_le_bytes(
        b.get(at..at + 2).context("ELF truncated")?.try_into()?,
    ))
}

fn u32_at(b: &[u8], at: usize) -> Result<u32> {
    Ok(u32::from_le_bytes(
        b.get(at..at + 4).context("ELF truncated")?.try_into()?,
    ))
}

/// Sizes of a 32-bit little-endian ARM ELF.
pub fn sizes(elf: &[u8]) -> Result<Sizes> {
    if elf.get(..4) != Some(b"\x7fELF") || elf.get(4) != Some(&1) || elf.get(5) != Some(&1) {
        bail!("not a 32-bit little-endian ELF file");
    }
    let shoff = u32_at(elf, 0x20)? as usize;
    let shentsize = usize::from(u16_at(elf, 0x2E)?);
    let shnum = usize::from(u16_at(elf, 0x30)?);
    let mut s = Sizes::default();
    for i in 0..shnum {
        let h = shoff + i * shentsize;
        let (ty, flags, addr, size) = (
            u32_at(elf, h + 4)?,
            u32_at(elf, h + 8)?,
            u32_at(elf, h + 12)?,
            u64::from(u32_at(elf, h + 20)?),
        );
        if flags & SHF_ALLOC == 0 || size == 0 {
            continue;
        }
        match (addr >= RAM_START, ty == SHT_NOBITS) {
            (false, _) => s.text += size,
            (true, false) => s.data += size,
            (true, true) => s.bss += size,
        }
    }
    Ok(s)
}

const SHT_SYMTAB: u32 = 2;

/// The address of the symbol `name` (for a Thumb function, without the Thumb bit), from the ELF's symbol
/// table; an error if it has none or no such symbol.
pub fn symbol(elf: &[u8], name: &str) -> Result<u32> {
    if elf.get(..4) != Some(b"\x7fELF") || elf.get(4) != Some(&1) || elf.get(5) != Some(&1) {
        bail!("not a 32-bit little-endian ELF file");
    }
    let shoff = u32_at(elf, 0x20)? as usize;
    let shentsize = usize::from(u16_at(elf, 0x2E)?);
    let shnum = usize::from(u16_at(elf, 0x30)?);
    let section = |i: usize| -> Result<(u32, usize, usize, usize)> {
        let h = shoff + i * shentsize;
        Ok((
            u32_at(elf, h + 4)?,
            u32_at(elf, h + 16)? as usize,
            u32_at(elf, h + 20)? as usize,
            u32_at(elf, h + 24)? as usize,
        ))
    };
    for i in 0..shnum {
        let (ty, off, size, link) = section(i)?;
        if ty != SHT_SYMTAB {
            continue;
        }
        let (_, stroff, strsize, _) = section(link)?;
        let strtab = elf
            .get(stroff..stroff + strsize)
            .context("ELF string table truncated")?;
        for e in (off..off + size).step_by(16) {
            let name_at = u32_at(elf, e)? as usize;
            let value = u32_at(elf, e + 4)?;
            let sym = strtab
                .get(name_at..)
                .and_then(|t| t.split(|&b| b == 0).next());
            if sym == Some(name.as_bytes()) {
                return Ok(value & !1);
            }
        }
    }
    bail!("the ELF has no symbol {name}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_non_elf() {
        assert!(sizes(b"not an elf").is_err());
        assert!(sizes(b"\x7fELF\x01\x01").is_err());
    }
}
