//! A little-endian CDR (XCDR1, what ROS 2 uses) writer: the 4-byte encapsulation header `00 01 00 00`, then each
//! primitive aligned to its own size counted from the end of the header, strings as a `u32` length that includes
//! the terminating NUL, sequences as a `u32` count and their elements.

/// The encapsulation header of little-endian CDR: representation id CDR_LE (`00 01`) and options `00 00`.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A message being written; [`CdrWriter::finish`] returns its bytes with the header.
pub struct CdrWriter {
    bytes: Vec<u8>,
}

impl CdrWriter {
    pub fn new() -> Self {
        CdrWriter {
            bytes: CDR_LE_HEADER.to_vec(),
        }
    }

    /// Pads with zeros so that the next value starts at a multiple of `size` past the header.
    fn align(&mut self, size: usize) {
        let offset = self.bytes.len() - CDR_LE_HEADER.len();
        let pad = (size - offset % size) % size;
        self.bytes.resize(self.bytes.len() + pad, 0);
    }

    pub fn u8(&mut self, v: u8) {
        self.bytes.push(v);
    }

    pub fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence's element count (or a string's length), which CDR writes as a `u32`.
    pub fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).expect("a CDR sequence holds fewer than 2^32 elements"));
    }

    /// A string: its length with the NUL, its UTF-8 bytes, the NUL.
    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.bytes.extend_from_slice(s.as_bytes());
        self.bytes.push(0);
    }

    /// A `uint8[]`: its length and its bytes.
    pub fn bytes(&mut self, b: &[u8]) {
        self.len(b.len());
        self.bytes.extend_from_slice(b);
    }

    pub fn finish(self) -> Vec<u8> {
        self.bytes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_the_end_of_the_header() {
        let mut w = CdrWriter::new();
        w.u8(7); // offset 0
        w.f64(1.0); // padded to offset 8
        w.bool(true); // offset 16
        w.i32(-2); // padded to offset 20
        #[rustfmt::skip]
        let want = [
            0, 1, 0, 0,
            7, 0, 0, 0, 0, 0, 0, 0,
            0, 0, 0, 0, 0, 0, 0xf0, 0x3f, // 1.0 = 0x3ff0_0000_0000_0000
            1, 0, 0, 0,
            0xfe, 0xff, 0xff, 0xff,
        ];
        assert_eq!(w.finish(), want);
    }

    #[test]
    fn strings_count_their_nul() {
        let mut w = CdrWriter::new();
        w.string("ab");
        w.string("");
        assert_eq!(
            w.finish(),
            [0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', 0, 0, 1, 0, 0, 0, 0]
        );
    }
}
