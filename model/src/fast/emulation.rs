//! The gemm's micro-kernels, and the vector kinds of the element-wise loops, behind a C interface,
//! for running them on an emulated CPU (`model/emulation/`): a CPU this machine lacks (AVX-512,
//! AVX512_BF16) runs them on this process's own memory, and they are held to the same definition
//! as the kernels the machine has. Only with the `emulation` feature; not part of the crate's
//! interface.
//!
//! [`topomap_probe_pack`] packs (and allocates) on the real CPU; [`topomap_probe_run`] is the
//! call the emulator makes: it allocates nothing, takes no lock, detects nothing (the CPU
//! feature cache holds the real CPU's answers), and reads only the memory it is given.

use super::gemm::{Epilogue, Format, Isa, Job, Packed, Runs};
use super::SendPtr;

/// A packed matrix and where its panels lie, for the emulator to map.
pub struct Probe {
    packed: Packed,
}

/// Packs the row-major `k × n` matrix at `b`: `format` 0 is f32, 1 bf16, 2 bf16 pairs. Returns
/// a handle for [`topomap_probe_run`], freed by [`topomap_probe_free`].
///
/// # Safety
/// `b` points to `k·n` floats.
#[no_mangle]
pub unsafe extern "C" fn topomap_probe_pack(
    b: *const f32,
    k: usize,
    n: usize,
    format: u32,
) -> *mut Probe {
    let format = match format {
        0 => Format::F32,
        1 => Format::Bf16,
        _ => Format::Bf16Pairs,
    };
    // SAFETY: the caller's contract.
    let b = unsafe { std::slice::from_raw_parts(b, k * n) };
    Box::into_raw(Box::new(Probe {
        packed: Packed::new(b, k, n, format),
    }))
}

/// The bytes of the probe itself and the address and bytes of its panels, through `out`: the
/// memory [`topomap_probe_run`] reads besides A, C and the bias.
///
/// # Safety
/// `probe` comes from [`topomap_probe_pack`]; `out` has room for 3 values.
#[no_mangle]
pub unsafe extern "C" fn topomap_probe_memory(probe: *const Probe, out: *mut usize) {
    // SAFETY: the caller's contract.
    let (probe, out) = unsafe { (&*probe, std::slice::from_raw_parts_mut(out, 3)) };
    let (at, bytes) = probe.packed.memory();
    out.copy_from_slice(&[std::mem::size_of::<Probe>(), at, bytes]);
}

/// `C = A·B` (or `relu(A·B + bias)` when `bias` is not null) on one thread with the kernel
/// `isa`: 0 AVX-512, 1 AVX512_BF16, 2 AVX2, 3 portable. A row's `k` floats are consecutive
/// when `run_len` is 0, else in runs of `run_len` floats, `run_stride` apart (as the stem reads
/// its padded image).
///
/// # Safety
/// As the gemm's: `a` holds `rows` rows of `k` floats at stride `lda` (each laid out as the
/// runs say), `c` rows of `n` at stride `ldc`, `bias` `n` floats; the CPU (real or emulated)
/// has the kernel's features, and the kernel reads the probe's format (runs: f32 or bf16).
#[no_mangle]
pub unsafe extern "C" fn topomap_probe_run(
    isa: u32,
    probe: *const Probe,
    rows: usize,
    a: *const f32,
    lda: usize,
    c: *mut f32,
    ldc: usize,
    bias: *const f32,
    run_len: usize,
    run_stride: usize,
) {
    // SAFETY: the caller's contract.
    let packed = unsafe { &(*probe).packed };
    let bias = (!bias.is_null()).then(|| {
        // SAFETY: the caller's contract.
        unsafe { std::slice::from_raw_parts(bias, packed.n) }
    });
    let job = Job {
        a: SendPtr(a.cast_mut()),
        lda,
        runs: match run_len {
            0 => Runs::PLAIN,
            len => Runs {
                len,
                stride: run_stride,
            },
        },
        b: packed,
        c: SendPtr(c),
        ldc,
        epilogue: bias.map_or(Epilogue::None, Epilogue::BiasRelu),
    };
    let isa = match isa {
        #[cfg(target_arch = "x86_64")]
        0 => Isa::Avx512,
        #[cfg(target_arch = "x86_64")]
        1 => Isa::Avx512Bf16,
        #[cfg(target_arch = "x86_64")]
        2 => Isa::Avx2,
        _ => Isa::Portable,
    };
    // SAFETY: the caller's contract.
    unsafe { job.run(isa, 0..rows, 0..packed.n.div_ceil(super::gemm::NR)) };
}

/// The vector kinds of the element-wise loops (`fast::vector`): add, sub, mul and max of the 16
/// lanes at `a` and `b` into the 64 floats at `out`, operation by operation, on kind `kind`: 0
/// AVX-512, 1 AVX2, else eight portable lanes.
///
/// # Safety
/// `a` and `b` point to 16 floats, `out` to 64; the CPU (real or emulated) has the kind's features.
#[no_mangle]
pub unsafe extern "C" fn topomap_probe_vectors(
    kind: u32,
    a: *const f32,
    b: *const f32,
    out: *mut f32,
) {
    // SAFETY: the caller's contract.
    let (a, b) = unsafe { (&*a.cast::<[f32; 16]>(), &*b.cast::<[f32; 16]>()) };
    // SAFETY: the caller's contract, for each kind.
    let ops = unsafe {
        match kind {
            #[cfg(target_arch = "x86_64")]
            0 => super::vector::lane_ops_avx512(a, b),
            #[cfg(target_arch = "x86_64")]
            1 => super::vector::lane_ops_avx2(a, b),
            _ => super::vector::lane_ops::<super::vector::Lanes>(a, b),
        }
    };
    // SAFETY: the caller's contract.
    unsafe { out.cast::<[[f32; 16]; 4]>().write_unaligned(ops) };
}

/// Frees a probe.
///
/// # Safety
/// `probe` comes from [`topomap_probe_pack`] and is not used again.
#[no_mangle]
pub unsafe extern "C" fn topomap_probe_free(probe: *mut Probe) {
    // SAFETY: the caller's contract.
    drop(unsafe { Box::from_raw(probe) });
}
