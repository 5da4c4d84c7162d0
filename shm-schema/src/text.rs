//! Fixed-capacity UTF-8 text inside payloads.

/// Copies `text` into `buf`, truncated at a character boundary so it stays valid UTF-8, and
/// zero-fills the rest. Returns the number of bytes stored.
pub fn write_text(buf: &mut [u8], text: &str) -> u32 {
    let mut len = text.len().min(buf.len());
    while !text.is_char_boundary(len) {
        len -= 1;
    }
    buf[..len].copy_from_slice(&text.as_bytes()[..len]);
    buf[len..].fill(0);
    len as u32
}

/// The text stored by [`write_text`]; `None` when `len` is out of range or the bytes are not
/// UTF-8 (a corrupt or foreign sample).
pub fn read_text(buf: &[u8], len: u32) -> Option<&str> {
    let len = usize::try_from(len).ok()?;
    std::str::from_utf8(buf.get(..len)?).ok()
}

/// The text of a zero-terminated name field (`[u8; N]` padded with zeros).
pub fn read_name(buf: &[u8]) -> &str {
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    std::str::from_utf8(&buf[..end]).unwrap_or("<invalid utf-8>")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncation_keeps_utf8_valid() {
        let mut buf = [0xffu8; 5];
        // "aé€" is 1 + 2 + 3 bytes: only "aé" fits in 5.
        let len = write_text(&mut buf, "aé€");
        assert_eq!(len, 3);
        assert_eq!(read_text(&buf, len), Some("aé"));
        assert_eq!(&buf[3..], &[0, 0]);
        assert_eq!(read_text(&buf, 9), None);
    }

    #[test]
    fn names_stop_at_the_first_zero() {
        let mut buf = [0u8; 8];
        write_text(&mut buf, "chunks");
        assert_eq!(read_name(&buf), "chunks");
    }
}
