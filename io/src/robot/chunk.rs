//! Decompressing a chunk of records (ROS 1 bags: none, bz2, lz4; MCAP: "", zstd, lz4).
//!
//! A chunk is decompressed whole, reading at most one byte more than its header's uncompressed
//! size, so a lying header can neither make the reader allocate in advance nor read without end.

use std::io::Read;

/// `data` decompressed by `compression`; `size` is the uncompressed size the chunk header states.
pub(crate) fn decompress(compression: &str, data: &[u8], size: u64) -> Result<Vec<u8>, String> {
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
    if out.len() as u64 != size {
        return Err(format!(
            "{compression:?} data is {} bytes uncompressed, the header says {size}",
            out.len()
        ));
    }
    Ok(out)
}

fn read_bounded(r: impl Read, size: u64) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    r.take(size.saturating_add(1))
        .read_to_end(&mut out)
        .map_err(|e| format!("does not decompress: {e}"))?;
    Ok(out)
}
