//! The two wire formats of ROS messages, read field by field.
//!
//! ```text
//! ROS 1: little-endian, packed (no alignment); string = u32 length + bytes (no NUL);
//!        sequence = u32 count + elements; Header = seq u32, stamp (secs u32, nsecs u32), frame_id.
//! CDR (ROS 2): 4-byte encapsulation header [0, kind, 0, 0], kind 0/2 = big-endian, 1/3 = little-endian;
//!        each primitive aligned to its size, counted from the end of the encapsulation header;
//!        string = u32 length counting a trailing NUL + bytes + NUL; Header = stamp (sec i32, nanosec u32),
//!        frame_id (no seq).
//! ```
//!
//! Every read checks the remaining bytes first, so no input panics, and a length read from the
//! message can never ask for more than the message holds.

use super::error::DecodeError;

/// Which serialization a message uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// ROS 1 serialization.
    Ros1,
    /// ROS 2's CDR (XCDR1 as rosbag2 writes it).
    Cdr,
}

/// A cursor over one serialized message.
pub(crate) struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
    /// Where alignment is counted from (just after the CDR encapsulation header).
    origin: usize,
    little: bool,
    wire: Wire,
}

type Result<T> = std::result::Result<T, DecodeError>;

impl<'a> Reader<'a> {
    /// A reader at the start of `data` (for CDR, after checking its encapsulation header).
    pub(crate) fn new(data: &'a [u8], wire: Wire) -> Result<Self> {
        match wire {
            Wire::Ros1 => Ok(Reader {
                data,
                pos: 0,
                origin: 0,
                little: true,
                wire,
            }),
            Wire::Cdr => {
                let head = data
                    .get(..4)
                    .ok_or_else(|| DecodeError::new("shorter than the CDR encapsulation header"))?;
                let little = match (head[0], head[1]) {
                    (0, 0) | (0, 2) => false,
                    (0, 1) | (0, 3) => true,
                    _ => {
                        return Err(DecodeError::new(format!(
                            "unknown CDR encapsulation {:02x}{:02x}",
                            head[0], head[1]
                        )))
                    }
                };
                Ok(Reader {
                    data,
                    pos: 4,
                    origin: 4,
                    little,
                    wire,
                })
            }
        }
    }

    fn align(&mut self, n: usize) {
        if self.wire == Wire::Cdr {
            let off = (self.pos - self.origin) % n;
            if off != 0 {
                self.pos += n - off;
            }
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&end| end <= self.data.len())
            .ok_or_else(|| {
                DecodeError::new(format!(
                    "truncated: needs {n} bytes at offset {}, has {}",
                    self.pos,
                    self.data.len().saturating_sub(self.pos)
                ))
            })?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self) -> Result<[u8; N]> {
        self.align(N);
        let mut b = [0u8; N];
        b.copy_from_slice(self.take(N)?);
        if !self.little {
            b.reverse();
        }
        Ok(b)
    }

    pub(crate) fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    pub(crate) fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.fixed()?))
    }

    pub(crate) fn i32(&mut self) -> Result<i32> {
        Ok(i32::from_le_bytes(self.fixed()?))
    }

    pub(crate) fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.fixed()?))
    }

    /// A sequence or string length, refused when it would exceed the remaining bytes.
    fn len(&mut self, elem: usize) -> Result<usize> {
        let n = self.u32()? as usize;
        let rest = self.data.len().saturating_sub(self.pos);
        if n.saturating_mul(elem) > rest {
            return Err(DecodeError::new(format!(
                "length {n} at offset {} exceeds the {rest} bytes left",
                self.pos
            )));
        }
        Ok(n)
    }

    pub(crate) fn string(&mut self) -> Result<String> {
        let n = self.len(1)?;
        let mut bytes = self.take(n)?;
        if self.wire == Wire::Cdr {
            // The length counts the NUL terminator.
            bytes = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        }
        String::from_utf8(bytes.to_vec()).map_err(|_| DecodeError::new("string is not UTF-8"))
    }

    /// A `uint8[]` field, borrowed.
    pub(crate) fn bytes(&mut self) -> Result<&'a [u8]> {
        let n = self.len(1)?;
        self.take(n)
    }

    /// A sequence's element count, checked against the remaining bytes at `min_size` per element.
    pub(crate) fn seq_len(&mut self, min_size: usize) -> Result<usize> {
        self.len(min_size)
    }

    /// `std_msgs/Header`: the stamp in seconds and the frame id.
    pub(crate) fn header(&mut self) -> Result<(f64, String)> {
        let (sec, nsec) = match self.wire {
            Wire::Ros1 => {
                self.u32()?; // seq
                (f64::from(self.u32()?), self.u32()?)
            }
            Wire::Cdr => (f64::from(self.i32()?), self.u32()?),
        };
        let frame = self.string()?;
        Ok((sec + f64::from(nsec) * 1e-9, frame))
    }

    /// Three f64 (`Point`, `Vector3`).
    pub(crate) fn vec3(&mut self) -> Result<[f64; 3]> {
        Ok([self.f64()?, self.f64()?, self.f64()?])
    }

    /// Four f64 (`Quaternion`, x y z w).
    pub(crate) fn quat(&mut self) -> Result<[f64; 4]> {
        Ok([self.f64()?, self.f64()?, self.f64()?, self.f64()?])
    }

    /// Skips `n` f64 (a covariance).
    pub(crate) fn skip_f64(&mut self, n: usize) -> Result<()> {
        for _ in 0..n {
            self.f64()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_aligns_from_after_the_encapsulation_header() {
        // [enc LE] u8=7, pad 7, f64=1.5
        let mut d = vec![0, 1, 0, 0, 7, 0, 0, 0, 0, 0, 0, 0];
        d.extend(1.5f64.to_le_bytes());
        let mut r = Reader::new(&d, Wire::Cdr).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.f64().unwrap(), 1.5);
    }

    #[test]
    fn cdr_big_endian_and_nul_terminated_strings() {
        let d = [0, 0, 0, 0, 0, 0, 0, 3, b'a', b'b', 0];
        let mut r = Reader::new(&d, Wire::Cdr).unwrap();
        assert_eq!(r.string().unwrap(), "ab");
    }

    #[test]
    fn lengths_beyond_the_message_are_refused() {
        let d = [0xff, 0xff, 0xff, 0x7f, 1, 2];
        let mut r = Reader::new(&d, Wire::Ros1).unwrap();
        assert!(r.bytes().is_err());
    }
}
