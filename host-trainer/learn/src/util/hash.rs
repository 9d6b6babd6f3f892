//! Content fingerprints: what the experiment layer stores beside its outputs to tell a changed input from
//! an unchanged one.

/// CRC-64 (ECMA-182) of `bytes`, as 16 hex digits.
pub fn crc64_hex(bytes: &[u8]) -> String {
    let crc = crc::Crc::<u64>::new(&crc::CRC_64_ECMA_182);
    format!("{:016x}", crc.checksum(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_check_value_of_crc64_ecma_182() {
        // the catalogue's check value: the CRC of the ASCII digits 1 to 9
        assert_eq!(crc64_hex(b"123456789"), "6c40df5f0b497347");
        assert_ne!(crc64_hex(b"a"), crc64_hex(b"b"));
    }
}
