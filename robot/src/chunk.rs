//! Decompressing a chunk of records (ROS 1 bags: none, bz2, lz4; MCAP: "", zstd, lz4).
//!
//! A chunk is decompressed whole, within a budget: its header's uncompressed size must be at most
//! [`CHUNK_LIMIT`], checked before anything is decompressed, and the decompressor is read for at most one
//! byte more than that size, so a lying header can make the reader neither allocate in advance nor read
//! without end. Only one chunk is held at a time, so [`CHUNK_LIMIT`] also bounds the decompressed data in
//! memory whatever the bag: a 200 KB zstd chunk of zeros can honestly declare 6 GiB.

use std::io::Read;

use super::bag::MESSAGE_LIMIT;

/// The largest chunk decompressed, 320 MiB: the largest message read (256 MiB) and 64 MiB of others. Writers
/// close a chunk once it passes a target size (rosbag: 768 KiB, rosbag2's MCAP: 768 KiB to a few MiB), so an
/// honest chunk is at most its target and one message.
#[cfg(not(fuzzing))]
pub const CHUNK_LIMIT: u64 = MESSAGE_LIMIT + (64 << 20);
/// The fuzz targets' chunk limit, 1 MiB, so that their heap bound stays proportional to the input: a chunk
/// can expand 30000-fold, and the full limit would hide every other allocation a bag makes.
#[cfg(fuzzing)]
pub const CHUNK_LIMIT: u64 = 1 << 20;

/// `data` decompressed by `compression`; `size` is the uncompressed size the chunk header states.
pub(crate) fn decompress(compression: &str, data: &[u8], size: u64) -> Result<Vec<u8>, String> {
    if size > CHUNK_LIMIT && !matches!(compression, "none" | "") {
        return Err(format!(
            "{compression} data of {} bytes declares {size} bytes uncompressed, more than the {CHUNK_LIMIT} \
             a chunk may have",
            data.len()
        ));
    }
    let out = match compression {
        "none" | "" => data.to_vec(),
        "bz2" => read_bounded(bzip2::read::BzDecoder::new(data), size)?,
        // ROS 1's roslz4 and MCAP both write the LZ4 frame format.
        "lz4" => read_bounded(
            lz4::Decoder::new(data).map_err(|e| format!("lz4: {e}"))?,
            size,
        )?,
        "zstd" => read_bounded(
            zstd::stream::read::Decoder::with_buffer(data).map_err(|e| format!("zstd: {e}"))?,
            size,
        )?,
        other => {
            return Err(format!(
                "unknown compression {other:?} (none, bz2, lz4, zstd are known)"
            ))
        }
    };
    let len = out.len() as u64;
    if len > size {
        return Err(format!(
            "{compression} data of {} bytes expands past the {size} bytes its header states",
            data.len()
        ));
    }
    if len != size {
        return Err(format!(
            "{compression:?} data is {len} bytes uncompressed, the header says {size}"
        ));
    }
    Ok(out)
}

/// As much of the chunk data `data`, cut off or damaged, as decompresses: at most `size` bytes (and
/// [`CHUNK_LIMIT`]). A stream cut off gives what its whole compression blocks hold, as a streaming decoder gives
/// it; a stream damaged from some byte on (zeros where a power loss left the file's size written before its
/// data, say) gives what the longest prefix of `data` that decodes without an error gives, found by bisection:
/// a decoder that fails on a block may already have decoded the blocks before it in the same call, and drops
/// them.
pub(crate) fn decompress_prefix(compression: &str, data: &[u8], size: u64) -> Vec<u8> {
    let size = size.min(CHUNK_LIMIT);
    if matches!(compression, "none" | "") {
        return data[..data.len().min(size as usize)].to_vec();
    }
    match decode_prefix(compression, data, size) {
        (out, Ended::Cleanly | Ended::Cut) => return out,
        (_, Ended::Damaged) => {}
    }
    // The longest prefix that decodes without a damaged block: a longer one holds the same damage.
    let (mut good, mut bad) = (0, data.len());
    while bad - good > 1 {
        let mid = good + (bad - good) / 2;
        match decode_prefix(compression, &data[..mid], size).1 {
            Ended::Damaged => bad = mid,
            Ended::Cleanly | Ended::Cut => good = mid,
        }
    }
    decode_prefix(compression, &data[..good], size).0
}

/// How a decoder's stream ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ended {
    /// At the end of its data, or after `size` bytes.
    Cleanly,
    /// Its data ends inside a block or frame.
    Cut,
    /// At data that does not decode.
    Damaged,
}

/// What `data` decompresses to, up to `size` bytes or the first error, and how the stream ended.
fn decode_prefix(compression: &str, data: &[u8], size: u64) -> (Vec<u8>, Ended) {
    let mut out = Vec::new();
    let ended = match compression {
        "bz2" => read_prefix(bzip2::read::BzDecoder::new(data), size, &mut out),
        "lz4" => match lz4::Decoder::new(data) {
            Ok(d) => read_prefix(d, size, &mut out),
            Err(_) if data.len() < 15 => Ended::Cut,
            Err(_) => Ended::Damaged,
        },
        "zstd" => match zstd::stream::read::Decoder::with_buffer(data) {
            Ok(d) => read_prefix(d, size, &mut out),
            Err(_) => Ended::Damaged,
        },
        _ => Ended::Damaged,
    };
    (out, ended)
}

/// Appends what `r` yields to `out`, up to `size` bytes or its first error; an error of data that ends early
/// is a cut, any other damage.
fn read_prefix(r: impl Read, size: u64, out: &mut Vec<u8>) -> Ended {
    let mut r = r.take(size);
    let mut buf = vec![0u8; 1 << 16];
    loop {
        match r.read(&mut buf) {
            Ok(0) => return Ended::Cleanly,
            Ok(n) => out.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ended::Cut,
            Err(_) => return Ended::Damaged,
        }
    }
}

/// What `r` yields, up to one byte more than `size`. The buffer grows by doubling but never past `size + 1`,
/// so an honest chunk takes its own size, not the next power of two.
fn read_bounded(mut r: impl Read, size: u64) -> Result<Vec<u8>, String> {
    let cap = usize::try_from(size.saturating_add(1)).unwrap_or(usize::MAX);
    let (mut out, mut filled) = (Vec::new(), 0);
    loop {
        if filled == out.len() {
            if filled == cap {
                break;
            }
            let grown = (2 * out.len()).max(1 << 16).min(cap);
            out.try_reserve_exact(grown - out.len())
                .map_err(|_| format!("no memory for {grown} bytes of it"))?;
            out.resize(grown, 0);
        }
        match r.read(&mut out[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("does not decompress: {e}")),
        }
    }
    out.truncate(filled);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chunk_over_the_limit_is_refused_before_decompressing() {
        let zeros = zstd::encode_all(&[0u8; 4096][..], 1).unwrap();
        let err = decompress("zstd", &zeros, CHUNK_LIMIT + 1).unwrap_err();
        assert!(err.contains("more than the"), "{err}");
        // The same data with its true size, and with a header that understates it.
        assert_eq!(decompress("zstd", &zeros, 4096).unwrap(), [0u8; 4096]);
        let err = decompress("zstd", &zeros, 1000).unwrap_err();
        assert!(err.contains("expands past the 1000 bytes"), "{err}");
    }
}
