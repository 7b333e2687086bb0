//! A layout-aware GoogLeNet inference path for the CPU: the same function as
//! [`crate::googlenet`], computed with fewer passes over memory and a quarter of the 3×3 work.
//!
//! - Activations stay NHWC across layers (a pixels × channels matrix), so a 1×1 conv is one gemm
//!   on the activation itself, with no im2col and no layout change per call.
//! - Each BatchNorm is folded into its conv at load time, and the weights are packed once into
//!   the panels the gemm's micro-kernel streams ([`gemm`]); bias and ReLU are applied as each
//!   block of the output leaves the registers.
//! - The three 1×1 convs of an inception block that read the block's input (branch1, and the
//!   reductions of branch2 and branch3) are one gemm. Its output columns sit at the front of the
//!   block's output matrix, laid out `[reduce2 | reduce3 | branch1 | branch2 | branch3 | branch4]`:
//!   every branch writes straight into its channel slice (the gemm takes a row stride), so there
//!   is no concatenation copy, and the next layer reads columns `reduce2 + reduce3 ..` in place.
//! - The 3×3 convs (two thirds of the network's FLOPs) run as Winograd F(4×4, 3×3): 36 gemms
//!   on transformed tiles, 4× fewer multiplications (`winograd`); at 7 × 7 (inception 5a,
//!   5b), where an image has only four tiles, and for the narrow branch3 at 14 × 14, they run as
//!   direct gemms at every batch size, so that an image's features are the same bits whatever
//!   batch it ran in (`Branch3x3`). conv3, at 56 × 56, runs its three phases a block of tiles at
//!   a time, so that its transformed tiles stay in L2 (`Winograd::fused_step`). The strided 7×7
//!   conv1 gathers no patches: its input is laid out with its zero border, and each output row is
//!   a gemm whose rows of A are read in place from the image (`Conv::forward_padded`).
//! - The max-pools run across channels in SIMD lanes.
//! - The layers down to inception 3b (the head) run one image at a time (their activations and
//!   Winograd scratch for several images would spill from the caches); from 14 × 14 on, the
//!   images of a batch run together, so that the small layers' gemms get enough rows.
//! - Buffers live in a pool of workspaces that grow to the largest batch seen and are reused.
//!   They start on a cache line (`Floats`): AVX-512 loads and stores that straddle two lines
//!   made a pass 4–5 % slower.
//! - Threads: every step — a gemm, a transform, a pool — is cut into a few parts per thread,
//!   which a team of spinning threads (`team`) takes as each comes free, since a rayon scope
//!   per step costs more than many of the steps. A batch runs as one, so that its images
//!   share each layer's pass over the weights (running a chunk of the batch on each thread
//!   instead streams every weight once per chunk, and was slower at batch 8 on two threads:
//!   median pass 22–23 ms an image against 23–27 ms). The head is the exception: it reads its
//!   weights once per image anyway, so while a batch has an image left for every thread, each
//!   thread runs the head of images of its own, in buffers of its own, with no step to wait at
//!   (the head's hundred steps split across two threads scaled by only 1.3×). Within an
//!   inception block, works that do not depend on each other run as one step, their parts taken
//!   from one list (`team::run_together`): the 1×1 convs with branch4's pool, the two 3×3
//!   convs' transforms, their products with branch4's conv, their output transforms. On a
//!   machine shared with other tenants the threads run at different speeds from moment to
//!   moment, and an even split would make every step wait for the slower one.
//!
//! The gemm's micro-kernels (AVX-512, AVX512_BF16, AVX2 + FMA, NEON, portable) are chosen at run
//! time; the element-wise loops here are compiled for AVX-512 and AVX2 as well and chosen the same
//! way (`simd_dispatch!`), so the binary runs, and stays fast, on any x86-64 CPU; on aarch64
//! they run on NEON registers. [`crate::cpu`]
//! says what may be chosen: what the CPU has, up to the level `TOPOMAP_MAX_ISA` names. With
//! [`Precision::Bf16`] the weights are packed in the bf16 format the CPU's kernel reads.

use std::path::Path;
use std::sync::Mutex;

use candle_core::{DType, Device, Tensor};
use candle_nn::{Conv2d, Linear, Module, VarBuilder};

use crate::googlenet::{
    BasicConv2d, BatchNormMode, GoogLeNet, IMAGENET_MEAN, IMAGENET_STD, INCEPTION,
};
use crate::{Error, Precision, FEATURE_DIM};

/// Compiles the body of an element-wise function three times — for AVX-512, for AVX2 + FMA and
/// for the baseline — and calls the best one the running CPU supports. A function declared with
/// a type parameter, `fn name<V>(..)`, is generic over [`vector::Vector`] and has `V` =
/// [`vector::Avx512`], [`vector::Avx2`] or [`vector::Lanes`] in the three. On aarch64 the body
/// is compiled twice, with `V` = [`vector::Neon`] and [`vector::Lanes`] (a function without `V`
/// is then the same code in both: the baseline has NEON).
macro_rules! simd_dispatch {
    ($(#[$doc:meta])* fn $name:ident $(<$v:ident>)? ($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$doc])*
        pub(crate) fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn body$(<$v: $crate::fast::vector::Vector>)?($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512($($arg: $ty),*) {
                    body$(::<simd_dispatch!(@kind $v $crate::fast::vector::Avx512)>)?($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) {
                    body$(::<simd_dispatch!(@kind $v $crate::fast::vector::Avx2)>)?($($arg),*)
                }
                if crate::cpu::avx512f() {
                    // SAFETY: the CPU has the features avx512 is compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if crate::cpu::avx2_fma() {
                    // SAFETY: the CPU has the features avx2 is compiled for.
                    return unsafe { avx2($($arg),*) };
                }
            }
            // NEON is in every aarch64 target's baseline: the body is compiled for it as is.
            #[cfg(target_arch = "aarch64")]
            if crate::cpu::neon() {
                return body$(::<simd_dispatch!(@kind $v $crate::fast::vector::Neon)>)?($($arg),*);
            }
            body$(::<simd_dispatch!(@kind $v $crate::fast::vector::Lanes)>)?($($arg),*)
        }
    };
    // The vector type of a variant, for a function with type parameter `$v`.
    (@kind $v:ident $kind:ty) => { $kind };
}

mod aligned;
mod conv;
mod depthwise;
mod efficientnet;
#[cfg(feature = "emulation")]
#[doc(hidden)]
pub mod emulation;
mod gemm;
mod pool;
mod profile;
mod team;
mod vector;
mod winograd;

use aligned::Aligned;
use conv::Conv;
pub use efficientnet::FastEfficientNetLite0;
use gemm::Format;
use profile::Clock;
pub use profile::StageTime;
use team::Parts;
use winograd::Winograd;

/// `f(part)` for every part in `0..parts` on a team of `threads` threads, each taking the next part as it
/// finishes one (see [`team`]).
pub(crate) fn run_parts(threads: usize, parts: usize, f: impl Fn(usize) + Sync) {
    team::run_parts(threads, parts, |_, part| f(part));
}

/// Where an NHWC activation sits in a buffer: pixel `(b, y, x)` has its `c` channels at
/// `offset + ((b·h + y)·w + x)·stride ..`, `stride ≥ c`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct View {
    pub(crate) n: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) c: usize,
    pub(crate) stride: usize,
    pub(crate) offset: usize,
}

impl View {
    pub(crate) fn dense(n: usize, h: usize, w: usize, c: usize) -> Self {
        Self {
            n,
            h,
            w,
            c,
            stride: c,
            offset: 0,
        }
    }

    pub(crate) fn pixels(&self) -> usize {
        self.n * self.h * self.w
    }

    /// Index of the first channel of pixel `(b, y, x)`.
    pub(crate) fn at(&self, b: usize, y: usize, x: usize) -> usize {
        self.offset + ((b * self.h + y) * self.w + x) * self.stride
    }

    /// Floats a buffer needs to hold this view.
    fn len(&self) -> usize {
        self.offset + self.pixels() * self.stride
    }

    /// Channels `start .. start + c` of this view.
    fn columns(&self, start: usize, c: usize) -> Self {
        Self {
            c,
            offset: self.offset + start,
            ..*self
        }
    }
}

/// Runs `f(first_row, rows)` on `out`, a matrix of `rows` rows of `row_len` floats (the last row
/// may be cut short), cut into a few bands of rows per thread that the threads take as they come
/// free.
pub(crate) fn par_rows(
    threads: usize,
    rows: usize,
    row_len: usize,
    out: &mut [f32],
    f: impl Fn(usize, &mut [f32]) + Sync,
) {
    RowBands::new(threads, rows, row_len, out, f).run_alone(threads);
}

/// [`par_rows`] as the parts of a step: part `i` is band `i` of the rows (all of them when there
/// is one thread or one row).
pub(crate) struct RowBands<'a, F> {
    band: usize,
    row_len: usize,
    parts: usize,
    len: usize,
    out: SendPtr,
    f: F,
    /// `out` is written through the pointer while the step lives.
    _out: std::marker::PhantomData<&'a mut [f32]>,
}

impl<'a, F: Fn(usize, &mut [f32]) + Sync> RowBands<'a, F> {
    pub(crate) fn new(
        threads: usize,
        rows: usize,
        row_len: usize,
        out: &'a mut [f32],
        f: F,
    ) -> Self {
        let (band, parts) = match threads <= 1 || rows < 2 {
            true => (rows.max(1), 1),
            false => {
                let band = rows.div_ceil(team::parts_for(rows, threads));
                (band, rows.div_ceil(band))
            }
        };
        Self {
            band,
            row_len,
            parts,
            len: out.len(),
            out: SendPtr(out.as_mut_ptr()),
            f,
            _out: std::marker::PhantomData,
        }
    }
}

impl<F: Fn(usize, &mut [f32]) + Sync> team::Parts for RowBands<'_, F> {
    fn count(&self) -> usize {
        self.parts
    }

    fn run(&self, _member: usize, i: usize) {
        let floats = self.band * self.row_len;
        let start = (i * floats).min(self.len);
        let end = match i + 1 == self.parts {
            true => self.len,
            false => ((i + 1) * floats).min(self.len),
        };
        // SAFETY: the bands are disjoint parts of `out`, which is borrowed mutably while the
        // step lives.
        let chunk =
            unsafe { std::slice::from_raw_parts_mut(self.out.get().add(start), end - start) };
        (self.f)(i * self.band, chunk);
    }
}

/// A column view of a matrix that one of the works of a step writes while others write other
/// columns of the same rows ([`ColumnsMut::split`] borrows the matrix once for all of them).
pub(crate) struct ColumnsMut<'a> {
    matrix: SendPtr,
    len: usize,
    pub(crate) view: View,
    _matrix: std::marker::PhantomData<&'a mut [f32]>,
}

impl<'a> ColumnsMut<'a> {
    /// `views` of `matrix`: views of the same rows (one row stride) whose column ranges do not
    /// overlap, each inside `matrix`.
    pub(crate) fn split<const N: usize>(matrix: &'a mut [f32], views: [View; N]) -> [Self; N] {
        for (i, a) in views.iter().enumerate() {
            let end = a.offset + a.pixels().saturating_sub(1) * a.stride + a.c;
            assert!(
                end <= matrix.len() && a.offset + a.c <= a.stride,
                "a view of the matrix"
            );
            for b in &views[i + 1..] {
                assert_eq!(a.stride, b.stride, "views of one matrix");
                let apart = a.offset + a.c <= b.offset || b.offset + b.c <= a.offset;
                assert!(apart, "overlapping columns {a:?} and {b:?}");
            }
        }
        let (len, ptr) = (matrix.len(), SendPtr(matrix.as_mut_ptr()));
        views.map(|view| Self {
            matrix: ptr,
            len,
            view,
            _matrix: std::marker::PhantomData,
        })
    }

    /// The whole of a view of `matrix` (checked as by [`ColumnsMut::split`]).
    pub(crate) fn of(matrix: &'a mut [f32], view: View) -> Self {
        let [one] = Self::split(matrix, [view]);
        one
    }

    /// The channels of this view at pixel (b, y, x).
    ///
    /// # Safety
    /// No other reference to them may live as long as the slice: each part of a step writes
    /// pixels of its own.
    #[allow(clippy::mut_from_ref)]
    pub(crate) unsafe fn pixel(&self, b: usize, y: usize, x: usize) -> &mut [f32] {
        let at = self.view.at(b, y, x);
        assert!(
            at + self.view.c <= self.len,
            "pixel ({b}, {y}, {x}) outside the matrix"
        );
        // SAFETY: inside the matrix, which `split` borrowed mutably for 'a; no other view of the
        // split has these columns, and the caller keeps its own parts apart.
        unsafe { std::slice::from_raw_parts_mut(self.matrix.get().add(at), self.view.c) }
    }

    /// A pointer to the view's first float (its offset into the matrix) and how many floats of
    /// the matrix follow it, for a gemm that writes this view's columns.
    pub(crate) fn raw(&self) -> (SendPtr, usize) {
        (
            SendPtr(self.matrix.get().wrapping_add(self.view.offset)),
            self.len - self.view.offset.min(self.len),
        )
    }
}

/// A pointer into a buffer whose disjoint parts the threads of one step write.
#[derive(Clone, Copy)]
pub(crate) struct SendPtr(pub(crate) *mut f32);
// SAFETY: every user hands each thread a disjoint part of the buffer (or only reads it).
unsafe impl Send for SendPtr {}
// SAFETY: as above.
unsafe impl Sync for SendPtr {}

impl SendPtr {
    /// The pointer (a method, so that closures capture the whole `SendPtr`).
    pub(crate) fn get(self) -> *mut f32 {
        self.0
    }
}

/// A buffer of floats that starts on a cache line, so that no AVX-512 load or store of the
/// activations, whose pixels are multiples of 16 channels, straddles two lines (`malloc` starts
/// a large buffer 16 bytes past one).
type Floats = Aligned<f32>;

/// Copies image `i`'s head output (`one`, at the start of `a`) to its slot in `mid`, where the
/// batch of `n` images gathers; returns the batch's view of `mid`.
fn to_slot(mid: &mut Floats, (n, i): (usize, usize), one: View, a: &[f32]) -> View {
    let len = one.len();
    mid.grow(n * len)[i * len..][..len].copy_from_slice(&a[..len]);
    View { n, ..one }
}

/// The buffers a pass of one image or a whole batch runs its steps in.
#[derive(Debug, Default)]
struct Buffers {
    /// Activations ping-pong between these two.
    a: Floats,
    b: Floats,
    scratch: Scratch,
}

/// The steps' scratch space.
#[derive(Debug, Default)]
struct Scratch {
    /// Of inception branch2 and branch3, which run side by side (the head's convs use the
    /// first).
    branches: [BranchScratch; 2],
    /// The max-pooled input of inception branch4.
    pooled: Floats,
}

/// The scratch space of one conv.
#[derive(Debug, Default)]
struct BranchScratch {
    /// im2col patches, or the Winograd transform of a 3×3 conv's input.
    col: Floats,
    /// The Winograd products of a 3×3 conv, or the network's input in NHWC.
    products: Floats,
}

/// The buffers one batch runs in.
#[derive(Debug, Default)]
struct Workspace {
    /// What the steps split across the team run in.
    shared: Buffers,
    /// One set for each member of the team, where it runs the head of images of its own.
    members: Vec<Buffers>,
    /// The 14 × 14 activations of the whole batch, where the batched layers start.
    mid: Floats,
}

/// An inception block: the merged 1×1 gemm, the two 3×3 convs and branch4's pool projection.
#[derive(Debug, Clone)]
struct Block {
    /// torchvision's name of the block, `inception3a` … `inception5b`.
    name: &'static str,
    /// branch2.0, branch3.0 and branch1, in that column order.
    reduce: Conv,
    branch2: Branch3x3,
    branch3: Branch3x3,
    branch4: Conv,
}

impl Block {
    /// `side`: the height and width of the block's activations at 224 × 224 input (28, 14 or 7),
    /// which decides how its 3×3 convs run ([`Branch3x3`]).
    fn new(
        name: &'static str,
        block: &crate::googlenet::Inception,
        side: usize,
        format: Format,
    ) -> candle_core::Result<Self> {
        let conv = |c: &BasicConv2d| c.folded().cloned();
        let [b2_0, b2_1] = &block.branch2;
        let [b3_0, b3_1] = &block.branch3;
        Ok(Self {
            name,
            reduce: Conv::new(
                &[&conv(b2_0)?, &conv(b3_0)?, &conv(&block.branch1)?],
                format,
            )?,
            branch2: Branch3x3::new(&conv(b2_1)?, side <= 7, format)?,
            branch3: Branch3x3::new(&conv(b3_1)?, side <= 14, format)?,
            branch4: Conv::new(&[&conv(&block.branch4)?], format)?,
        })
    }

    /// Channels of the block's output.
    fn c_out(&self) -> usize {
        self.reduce.c_out - self.branch2.c_in() - self.branch3.c_in()
            + self.branch2.c_out()
            + self.branch3.c_out()
            + self.branch4.c_out
    }

    /// Where the block's works read and write: the output matrix is laid out `[reduce2 |
    /// reduce3 | branch1 | branch2 | branch3 | branch4]`, the pool of branch4 is a buffer of its
    /// own.
    fn layout(&self, input: View) -> candle_core::Result<Layout> {
        let (r2, r3) = (self.branch2.c_in(), self.branch3.c_in());
        let whole = View {
            stride: r2 + r3 + self.c_out(),
            ..View::dense(input.n, input.h, input.w, r2 + r3 + self.c_out())
        };
        let reduce = whole.columns(0, self.reduce.c_out);
        let out2 = whole.columns(reduce.c, self.branch2.c_out());
        let out3 = whole.columns(out2.offset + out2.c, self.branch3.c_out());
        Ok(Layout {
            whole,
            reduce,
            in2: whole.columns(0, r2),
            in3: whole.columns(r2, r3),
            out2,
            out3,
            out4: whole.columns(out3.offset + out3.c, self.branch4.c_out),
            // MaxPool2d(3, stride=1, padding=1, ceil_mode=True)
            pooled: pool::max_pool_view(input, 3, 1, 1)?,
            output: whole.columns(r2 + r3, self.c_out()),
        })
    }

    /// Runs the block on `input` (in `src`), writing `dst`; returns the view of its output.
    fn forward(
        &self,
        src: &[f32],
        input: View,
        dst: &mut Floats,
        scratch: &mut Scratch,
        threads: usize,
        clock: &mut Clock,
    ) -> candle_core::Result<View> {
        let layout = self.layout(input)?;
        let dst = dst.grow(layout.whole.len());
        let pooled = scratch.pooled.grow(layout.pooled.len());
        match threads {
            0 | 1 => self.one_thread(
                src,
                input,
                &layout,
                dst,
                pooled,
                &mut scratch.branches[0],
                clock,
            ),
            _ => self.side_by_side(
                src,
                input,
                &layout,
                dst,
                pooled,
                &mut scratch.branches,
                threads,
                clock,
            ),
        }
        Ok(layout.output)
    }

    /// The block on one thread: each conv's steps back to back, so that each step reads what
    /// the one before it wrote while it is still in the cache (branch4's pool right before its
    /// conv, the two 3x3 convs in the same scratch space).
    #[allow(clippy::too_many_arguments)]
    fn one_thread(
        &self,
        src: &[f32],
        input: View,
        layout: &Layout,
        dst: &mut [f32],
        pooled: &mut [f32],
        scratch: &mut BranchScratch,
        clock: &mut Clock,
    ) {
        let reduce = ColumnsMut::of(dst, layout.reduce);
        self.reduce
            .pointwise_step(src, input, reduce, 1)
            .run_alone(1);
        clock.lap(self.name, "reduce");
        // branch2, branch3: 3x3 convs (the paper's 5x5 is 3x3 in torchvision: pytorch/vision#906)
        for (branch, input, out, part) in [
            (&self.branch2, layout.in2, layout.out2, "branch2"),
            (&self.branch3, layout.in3, layout.out3, "branch3"),
        ] {
            branch.forward(dst, input, out, scratch, 1);
            clock.lap(self.name, part);
        }
        pool::max_pool(src, input, (3, 1, 1), pooled, layout.pooled, 1);
        clock.lap(self.name, "pool4");
        let out4 = ColumnsMut::of(dst, layout.out4);
        self.branch4
            .pointwise_step(pooled, layout.pooled, out4, 1)
            .run_alone(1);
        clock.lap(self.name, "branch4");
    }

    /// The block on several threads: four steps, each running works that do not depend on each
    /// other side by side, so that the small ones fill in where the big ones leave a thread
    /// waiting (on two threads at batch 1, 4–5 % faster a pass than a step per work).
    #[allow(clippy::too_many_arguments)]
    fn side_by_side(
        &self,
        src: &[f32],
        input: View,
        layout: &Layout,
        dst: &mut [f32],
        pooled: &mut [f32],
        [s2, s3]: &mut [BranchScratch; 2],
        threads: usize,
        clock: &mut Clock,
    ) {
        let Layout {
            in2,
            in3,
            out2,
            out3,
            ..
        } = *layout;
        // 1. The three 1x1 convs of the input, and branch4's pool of it.
        {
            let reduce = ColumnsMut::of(dst, layout.reduce);
            let reduce = self.reduce.pointwise_step(src, input, reduce, threads);
            let pool = pool::max_pool_step(src, input, (3, 1, 1), pooled, layout.pooled, threads);
            team::run_together(threads, &[&reduce, &pool]);
        }
        clock.lap(self.name, "reduce+pool4");
        // 2. The 3x3 convs' input transforms (or patches) of the reduced columns.
        {
            let first2 = self.branch2.input_step(dst, in2, s2, threads);
            let first3 = self.branch3.input_step(dst, in3, s3, threads);
            team::run_together(threads, &[&*first2, &*first3]);
        }
        clock.lap(self.name, "branch2+3 in");
        // 3. Their products (or direct gemms), and branch4's 1x1 conv of the pool.
        {
            let [o2, o3, o4] = ColumnsMut::split(dst, [out2, out3, layout.out4]);
            let middle2 = self.branch2.middle_step(s2, in2, o2, threads);
            let middle3 = self.branch3.middle_step(s3, in3, o3, threads);
            let branch4 = self
                .branch4
                .pointwise_step(pooled, layout.pooled, o4, threads);
            team::run_together(threads, &[&*middle2, &branch4, &*middle3]);
        }
        clock.lap(self.name, "branch2+3+4");
        // 4. Their output transforms (the direct convs have none).
        {
            let [o2, o3] = ColumnsMut::split(dst, [out2, out3]);
            let outputs = [
                self.branch2.output_step(s2, o2, threads),
                self.branch3.output_step(s3, o3, threads),
            ];
            let outputs: Vec<&dyn Parts> = outputs.iter().flatten().map(|o| &**o).collect();
            team::run_together(threads, &outputs);
        }
        clock.lap(self.name, "branch2+3 out");
    }
}

/// The side of the activations inception block `name` runs on at 224 × 224 input: 28 for
/// 3a–3b, 14 for 4a–4e, 7 for 5a–5b.
fn block_side(name: &str) -> usize {
    match name.as_bytes()["inception".len()] {
        b'3' => 28,
        b'4' => 14,
        _ => 7,
    }
}

/// The views of an inception block's works (see [`Block::layout`]).
struct Layout {
    /// The block's output matrix.
    whole: View,
    /// The merged 1×1 convs' columns.
    reduce: View,
    /// The inputs of branch2 and branch3 (columns of `reduce`).
    in2: View,
    in3: View,
    /// The outputs of the branches.
    out2: View,
    out3: View,
    out4: View,
    /// Branch4's pool of the block's input.
    pooled: View,
    /// The block's output: the channels after the reductions.
    output: View,
}

/// The 3×3 conv of inception branch 2 or 3: Winograd F(4×4, 3×3), or a direct im2col gemm
/// whatever the batch — for both branches at 7 × 7 (inception 5a and 5b), and for branch3 at
/// 14 × 14 too (4a–4e). At 7 × 7 an image has only 4 Winograd tiles, so at batch 1 or 2 each of
/// the 36 products streams its share of weights four times the direct conv's for a handful of
/// rows, and the direct gemm, with 49 rows an image, is faster (+3 % a pass at batch 1 on one
/// thread). Branch3 reads only 16–48 channels, so at 14 × 14 its 36 products of 16 tiles are too
/// small to pay for the transforms: there the direct conv took 0.69–0.93× the time on one thread
/// (an Intel Skylake-SP), while at 28 × 28, and for branch2's 96–160 channels at 14 × 14,
/// Winograd stays ahead. At larger batches Winograd would save a little more, but the two round
/// differently, and one algorithm for every batch keeps an image's features independent, bit for
/// bit, of the batch and the thread count it ran with (so a map built image by image equals one
/// built from batched extraction).
#[derive(Debug, Clone)]
enum Branch3x3 {
    Winograd(Winograd),
    /// Packed for the direct gemm: both branches at 7 × 7, branch3 at 14 × 14.
    Direct(Conv),
}

impl Branch3x3 {
    fn new(conv: &Conv2d, direct: bool, format: Format) -> candle_core::Result<Self> {
        Ok(match direct {
            true => Self::Direct(Conv::new(&[conv], format)?),
            false => Self::Winograd(Winograd::new(conv, format)?),
        })
    }

    fn c_in(&self) -> usize {
        match self {
            Self::Winograd(conv) => conv.c_in,
            Self::Direct(conv) => conv.c_in,
        }
    }

    fn c_out(&self) -> usize {
        match self {
            Self::Winograd(conv) => conv.c_out,
            Self::Direct(conv) => conv.c_out,
        }
    }

    /// The first of the branch's steps: the Winograd transform of its input, or its patches,
    /// from the columns `input` of `matrix` into `scratch`.
    fn input_step<'a>(
        &'a self,
        matrix: &'a [f32],
        input: View,
        scratch: &'a mut BranchScratch,
        threads: usize,
    ) -> Box<dyn Parts + 'a> {
        let BranchScratch { col, .. } = scratch;
        match self {
            Self::Direct(direct) => {
                let col = col.grow(input.pixels() * direct.patch_len());
                Box::new(direct.gather_step(matrix, input, col, threads))
            }
            Self::Winograd(winograd) => {
                let (vl, _) = winograd.scratch_len(input.n, input.h, input.w);
                Box::new(winograd.input_step(matrix, input, col.grow(vl), threads))
            }
        }
    }

    /// The second: the Winograd products, or the direct gemm into `out`.
    fn middle_step<'a>(
        &'a self,
        scratch: &'a mut BranchScratch,
        input: View,
        out: ColumnsMut<'a>,
        threads: usize,
    ) -> Box<dyn Parts + 'a> {
        let BranchScratch { col, products } = scratch;
        match self {
            Self::Direct(direct) => Box::new(direct.multiply_step(col, out, threads)),
            Self::Winograd(winograd) => {
                let (_, ml) = winograd.scratch_len(input.n, input.h, input.w);
                Box::new(winograd.products_step(col, products.grow(ml), input))
            }
        }
    }

    /// The third: the Winograd output transform into `out` (the direct conv has none).
    fn output_step<'a>(
        &'a self,
        scratch: &'a BranchScratch,
        out: ColumnsMut<'a>,
        threads: usize,
    ) -> Option<Box<dyn Parts + 'a>> {
        match self {
            Self::Direct(_) => None,
            Self::Winograd(winograd) => Some(Box::new(winograd.output_step(
                &scratch.products,
                out,
                threads,
            ))),
        }
    }

    /// Reads `input` and writes `output`, two column ranges of `matrix`: the three steps one
    /// after another.
    fn forward(
        &self,
        matrix: &mut [f32],
        input: View,
        output: View,
        scratch: &mut BranchScratch,
        threads: usize,
    ) {
        self.input_step(matrix, input, scratch, threads)
            .run_alone(threads);
        let out = ColumnsMut::of(matrix, output);
        self.middle_step(scratch, input, out, threads)
            .run_alone(threads);
        let out = ColumnsMut::of(matrix, output);
        if let Some(step) = self.output_step(scratch, out, threads) {
            step.run_alone(threads);
        }
    }
}

/// GoogLeNet for CPU inference: the function of [`GoogLeNet`] (torchvision's network in eval
/// mode), computed by the layout-aware path the module docs describe. Tests hold it to the
/// reference and to torchvision within 1e-4 relative; with its weights in bf16
/// ([`FastGoogLeNet::load_in`]), to cosine 0.999 of the f32 features.
#[derive(Debug)]
pub struct FastGoogLeNet {
    precision: Precision,
    conv1: Conv,
    conv2: Conv,
    conv3: Winograd,
    inception: [Block; 9],
    fc: Linear,
    /// `transform_input` as a per-channel `x·scale + shift`, applied while changing the input's
    /// layout.
    transform: ([f32; 3], [f32; 3]),
    workspaces: Mutex<Vec<Workspace>>,
}

impl FastGoogLeNet {
    /// Loads a safetensors file of torchvision's `state_dict` (extra keys are ignored); a bad
    /// file fails as [`GoogLeNet::load`] does.
    pub fn load(path: &Path) -> Result<Self, Error> {
        Self::load_in(path, Precision::F32)
    }

    /// [`FastGoogLeNet::load`], the weights of the convolutions stored in `precision` (each
    /// BatchNorm folded in first, in f32; the fc layer stays f32).
    pub fn load_in(path: &Path, precision: Precision) -> Result<Self, Error> {
        let net = GoogLeNet::load_with(path, &Device::Cpu, BatchNormMode::Folded)?;
        Self::from_reference(&net, precision)
    }

    /// Builds the network from a `VarBuilder` rooted at the `state_dict`'s top level.
    pub fn new(vb: VarBuilder) -> Result<Self, Error> {
        Self::new_in(vb, Precision::F32)
    }

    /// [`FastGoogLeNet::new`], the weights stored in `precision` as for
    /// [`FastGoogLeNet::load_in`].
    pub fn new_in(vb: VarBuilder, precision: Precision) -> Result<Self, Error> {
        Self::from_reference(&GoogLeNet::new_with(vb, BatchNormMode::Folded)?, precision)
    }

    /// The format the convolutions' weights are stored in.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Packs the folded convolutions of a reference network built with
    /// [`BatchNormMode::Folded`], which has read and checked every weight.
    fn from_reference(net: &GoogLeNet, precision: Precision) -> Result<Self, Error> {
        crate::cpu::max_level()?;
        Self::from_reference_as(net, precision, Format::for_cpu(precision))
    }

    /// [`FastGoogLeNet::from_reference`] with the weights packed in `format`.
    fn from_reference_as(
        net: &GoogLeNet,
        precision: Precision,
        format: Format,
    ) -> Result<Self, Error> {
        let single =
            |c: &BasicConv2d| -> candle_core::Result<Conv> { Conv::new(&[c.folded()?], format) };
        let blocks = net
            .inception
            .iter()
            .enumerate()
            .map(|(i, block)| {
                let name = INCEPTION[i].0;
                Block::new(name, block, block_side(name), format)
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        debug_assert_eq!(blocks.len(), INCEPTION.len());
        Ok(Self {
            precision,
            // f32 in every precision: its 37 KB stay in the caches, and f32 panels let it read
            // its patches in place (`Conv::forward_padded`).
            conv1: Conv::new(&[net.conv1.folded()?], Format::F32)?,
            conv2: single(&net.conv2)?,
            conv3: Winograd::new(net.conv3.folded()?, format)?,
            inception: blocks
                .try_into()
                .expect("the reference network has nine inception blocks"),
            fc: net.fc.clone(),
            transform: (
                IMAGENET_STD.map(|s| (s / 0.5) as f32),
                IMAGENET_MEAN.map(|m| ((m - 0.5) / 0.5) as f32),
            ),
            workspaces: Mutex::new(Vec::new()),
        })
    }

    /// The 1024-d features of a batch, as [`GoogLeNet::features`]: `x` is N×3×H×W f32
    /// (H = W = 224 for the trained weights), normalized as torchvision's eval transform leaves
    /// it; the result is N×1024.
    pub fn features(&self, x: &Tensor) -> Result<Tensor, Error> {
        if x.dtype() != DType::F32 || x.rank() != 4 || x.dim(1)? != 3 {
            return Err(Error::InputShape {
                shape: x.dims().to_vec(),
                dtype: x.dtype(),
            });
        }
        let (n, _, h, w) = x.dims4()?;
        let pixels = x.flatten_all()?.to_vec1::<f32>()?;
        let out = self.features_nchw(&pixels, (n, h, w))?;
        Ok(Tensor::from_vec(out, (n, FEATURE_DIM), &Device::Cpu)?)
    }

    /// [`FastGoogLeNet::features`] on a plain buffer: `pixels` holds `n` images of 3 × `h` × `w`
    /// floats (NCHW), the result `n` rows of 1024. Saves the tensor's copies when the caller
    /// fills the buffer itself. Runs on all of rayon's threads.
    pub fn features_nchw(
        &self,
        pixels: &[f32],
        size: (usize, usize, usize),
    ) -> Result<Vec<f32>, Error> {
        self.features_nchw_on(pixels, size, rayon::current_num_threads())
    }

    /// [`FastGoogLeNet::features_nchw`] on at most `threads` threads. With one, the whole pass
    /// runs on the calling thread: what a caller wants that keeps every thread busy with images
    /// of its own, rather than sharing each step.
    pub fn features_nchw_on(
        &self,
        pixels: &[f32],
        (n, h, w): (usize, usize, usize),
        threads: usize,
    ) -> Result<Vec<f32>, Error> {
        Ok(self.run(pixels, (n, h, w), threads, Clock::off())?.0)
    }

    /// [`FastGoogLeNet::features_nchw_on`], timing each stage of the pass: the features, and
    /// the wall time of each stage, summed over the images that ran it, in the order the stages
    /// first ran.
    pub fn profile(
        &self,
        pixels: &[f32],
        size: (usize, usize, usize),
        threads: usize,
    ) -> Result<(Vec<f32>, Vec<StageTime>), Error> {
        let (out, clock) = self.run(pixels, size, threads, Clock::on())?;
        Ok((out, clock.stages()))
    }

    /// The features, and `clock` with the laps of the pass.
    fn run(
        &self,
        pixels: &[f32],
        (n, h, w): (usize, usize, usize),
        threads: usize,
        mut clock: Clock,
    ) -> Result<(Vec<f32>, Clock), Error> {
        if pixels.len() != n * 3 * h * w {
            return Err(Error::InputShape {
                shape: vec![pixels.len()],
                dtype: DType::F32,
            });
        }
        let mut out = vec![0f32; n * FEATURE_DIM];
        if n > 0 {
            let threads = threads.max(1);
            self.run_batch(pixels, (n, h, w), &mut out, threads, &mut clock)?;
        }
        Ok((out, clock))
    }

    /// The ImageNet logits (N×1000) of a batch laid out as for [`FastGoogLeNet::features`].
    pub fn logits(&self, x: &Tensor) -> Result<Tensor, Error> {
        self.classify_features(&self.features(x)?)
    }

    /// The `fc` layer alone, as [`GoogLeNet::classify_features`].
    pub fn classify_features(&self, features: &Tensor) -> Result<Tensor, Error> {
        Error::check_features(features, FEATURE_DIM)?;
        Ok(self.fc.forward(features)?)
    }

    /// Runs `n` images with a workspace from the pool (a new one if all are in use).
    fn run_batch(
        &self,
        x: &[f32],
        size: (usize, usize, usize),
        out: &mut [f32],
        threads: usize,
        clock: &mut Clock,
    ) -> Result<(), Error> {
        let taken = self.workspaces.lock().expect("no panics while held").pop();
        let mut ws = taken.unwrap_or_default();
        clock.restart();
        let result = self.forward(x, size, &mut ws, out, threads, clock);
        self.workspaces
            .lock()
            .expect("no panics while held")
            .push(ws);
        Ok(result?)
    }

    fn forward(
        &self,
        x: &[f32],
        (n, h, w): (usize, usize, usize),
        ws: &mut Workspace,
        out: &mut [f32],
        threads: usize,
        clock: &mut Clock,
    ) -> candle_core::Result<()> {
        // The layers at 28 × 28 and above run one image at a time: their gemms have rows to
        // spare, and several images' activations and Winograd scratch would spill from the
        // caches (two images at a time through each member's head, sharing its passes over the
        // weights, ran batch 8 on two threads at 0.94 the speed in an A/B). From 14 × 14 on, the
        // images run together, so that the gemms of the small layers get enough rows.
        let Workspace {
            shared,
            members,
            mid,
        } = ws;
        // Images of their own for each thread while a batch has a round of them for every thread,
        // then the rest one at a time, each step split across the threads.
        let own = if threads > 1 { n - n % threads } else { 0 };
        let image = 3 * h * w;
        let mut v =
            self.heads_per_member(&x[..own * image], (n, h, w), members, mid, threads, clock)?;
        for i in own..n {
            let one = self.head(&x[i * image..][..image], (h, w), shared, threads, clock)?;
            v = Some(to_slot(mid, (n, i), one, &shared.a));
            clock.lap("pool3", "gather");
        }
        let v = v.expect("a batch of at least one image");
        let Buffers { a, b, scratch } = shared;
        let [_, _, i4a, i4b, i4c, i4d, i4e, i5a, i5b] = &self.inception;
        let mut v = i4a.forward(mid, v, a, scratch, threads, clock)?;
        // N x 14 x 14 x 512
        v = i4b.forward(a, v, b, scratch, threads, clock)?;
        // N x 14 x 14 x 512
        v = i4c.forward(b, v, a, scratch, threads, clock)?;
        // N x 14 x 14 x 512
        v = i4d.forward(a, v, b, scratch, threads, clock)?;
        // N x 14 x 14 x 528
        v = i4e.forward(b, v, a, scratch, threads, clock)?;
        // N x 14 x 14 x 832
        v = self.max_pool(a, v, (2, 2, 0), b, threads)?;
        clock.lap("pool4", "pool");
        // N x 7 x 7 x 832
        v = i5a.forward(b, v, a, scratch, threads, clock)?;
        // N x 7 x 7 x 832
        v = i5b.forward(a, v, b, scratch, threads, clock)?;
        // N x 7 x 7 x 1024 → AdaptiveAvgPool2d((1, 1)) and flatten: N x 1024
        pool::global_avg_pool(b, v, out);
        clock.lap("avgpool", "pool");
        Ok(())
    }

    /// The head of each image of `x` (`n` images are in the batch, its first ones in `x`), each
    /// image on one member of the team, in the member's own buffers: at a batch of a few images
    /// per thread this saves the wait at the end of each of the head's steps and keeps each
    /// image's activations in one core's caches; the weights are read once per image either way. Its
    /// activations go to the image's slot of `mid`; returns the batch's view of them (`None`
    /// when `x` is empty).
    fn heads_per_member(
        &self,
        x: &[f32],
        (n, h, w): (usize, usize, usize),
        members: &mut Vec<Buffers>,
        mid: &mut Floats,
        threads: usize,
        clock: &mut Clock,
    ) -> candle_core::Result<Option<View>> {
        let image = 3 * h * w;
        let images = x.len() / image;
        if images == 0 {
            return Ok(None);
        }
        members.resize_with(members.len().max(threads), Buffers::default);
        let members: Vec<_> = members
            .iter_mut()
            .map(|buffers| Mutex::new((buffers, clock.another())))
            .collect();
        let mid = Mutex::new((mid, None));
        team::run_parts(threads, images, |member, i| {
            let mut member = members[member].lock().expect("no panics while held");
            let (buffers, clock) = &mut *member;
            clock.restart();
            let one = self.head(&x[i * image..][..image], (h, w), buffers, 1, clock);
            let mut mid = mid.lock().expect("no panics while held");
            let (mid, view) = &mut *mid;
            match one {
                Ok(one) => {
                    view.get_or_insert(Ok(to_slot(mid, (n, i), one, &buffers.a)));
                }
                Err(e) => *view = Some(Err(e)),
            }
            clock.lap("pool3", "gather");
        });
        for member in members {
            let (_, theirs) = member.into_inner().expect("no panics while held");
            clock.absorb(theirs, threads);
        }
        clock.restart();
        let (_, view) = mid.into_inner().expect("no panics while held");
        view.transpose()
    }

    /// The layers up to inception 3b and the pool after it, for one image: its dense
    /// 14 × 14 × 480 activation ends in `buffers.a`.
    fn head(
        &self,
        x: &[f32],
        (h, w): (usize, usize),
        buffers: &mut Buffers,
        threads: usize,
        clock: &mut Clock,
    ) -> candle_core::Result<View> {
        let Buffers { a, b, scratch } = buffers;
        let BranchScratch { col, products } = &mut scratch.branches[0];
        let (scale, shift) = &self.transform;
        // 1 x 3 x 224 x 224 → 1 x 230 x 230 x 3: transform_input applied on the way, and the
        // zero border conv1 reads its patches from in place
        let c1 = &self.conv1;
        let v = View::dense(1, h + 2 * c1.padding, w + 2 * c1.padding, 3);
        let padded = products.grow(v.len());
        conv::nchw_to_nhwc(x, (scale, shift), v, c1.padding, padded, threads);
        clock.lap("input", "layout");
        let (oh, ow) = c1.out_size(h, w);
        let out = View::dense(1, oh, ow, c1.c_out);
        c1.forward_padded(padded, v, a.grow(out.len()), out, threads);
        let v = out;
        clock.lap("conv1", "conv");
        // 1 x 112 x 112 x 64
        let v = self.max_pool(a, v, (3, 2, 0), b, threads)?;
        clock.lap("pool1", "pool");
        // 1 x 56 x 56 x 64
        let c2 = &self.conv2;
        let out = View::dense(v.n, v.h, v.w, c2.c_out);
        c2.forward(b, v, a.grow(out.len()), out, threads);
        let v = out;
        clock.lap("conv2", "conv");
        // 1 x 56 x 56 x 64
        // conv3 runs block by block: at 56 × 56 its transformed input and products (7 MB an
        // image) would pass through memory between the three steps, while its transformed kernel
        // (1.8 MB), read once a block, stays in L3. The inception blocks' 3×3 convs keep the three
        // steps: at 28 × 28 their scratch stays in L3 anyway and the blocks were no faster, at
        // 14 × 14 their kernels are too large to read once a block.
        let c3 = &self.conv3;
        let c3_out = View::dense(v.n, v.h, v.w, c3.c_out);
        let blocks = col.grow(threads.max(1) * c3.block_scratch_len());
        let out = ColumnsMut::of(b.grow(c3_out.len()), c3_out);
        c3.fused_step(a, v, out, blocks, threads).run_alone(threads);
        clock.lap("conv3", "conv");
        let v = c3_out;
        // 1 x 56 x 56 x 192
        let mut v = self.max_pool(b, v, (3, 2, 0), a, threads)?;
        clock.lap("pool2", "pool");
        // 1 x 28 x 28 x 192
        let [i3a, i3b, ..] = &self.inception;
        v = i3a.forward(a, v, b, scratch, threads, clock)?;
        // 1 x 28 x 28 x 256
        v = i3b.forward(b, v, a, scratch, threads, clock)?;
        // 1 x 28 x 28 x 480
        self.max_pool(a, v, (3, 2, 0), b, threads)?;
        clock.lap("pool3", "pool");
        // 1 x 14 x 14 x 480, dense, in b: moved to a for the caller
        let v = pool::max_pool_view(v, 3, 2, 0)?;
        std::mem::swap(a, b);
        Ok(v)
    }

    fn max_pool(
        &self,
        src: &[f32],
        input: View,
        (kernel, stride, padding): (usize, usize, usize),
        dst: &mut Floats,
        threads: usize,
    ) -> candle_core::Result<View> {
        let out = pool::max_pool_view(input, kernel, stride, padding)?;
        let d = dst.grow(out.len());
        pool::max_pool(src, input, (kernel, stride, padding), d, out, threads);
        Ok(out)
    }
}

/// What the tests of both networks' bf16 formats share.
#[cfg(test)]
pub(crate) mod bf16_check {
    use super::gemm::Format;

    fn cosine(a: &[f32], b: &[f32]) -> f64 {
        let dot: f64 = a
            .iter()
            .zip(b)
            .map(|(&x, &y)| f64::from(x) * f64::from(y))
            .sum();
        let norm = |v: &[f32]| v.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>().sqrt();
        dot / (norm(a) * norm(b))
    }

    /// Each row of `dim` features that `features(format)` computes with weights in either bf16 format
    /// within cosine 0.999 of its row in f32, and not the same.
    pub(crate) fn both_formats_keep_a_cosine_of_0_999(
        dim: usize,
        features: impl Fn(Format) -> Vec<f32>,
    ) {
        let exact = features(Format::F32);
        for format in [Format::Bf16, Format::Bf16Pairs] {
            let rounded = features(format);
            for (i, (a, b)) in rounded.chunks(dim).zip(exact.chunks(dim)).enumerate() {
                let cos = cosine(a, b);
                eprintln!("{format:?}, input {i}: cosine {cos:.6} to f32");
                assert!(cos >= 0.999, "{format:?}, input {i}: cosine {cos}");
                assert_ne!(a, b, "{format:?} changed nothing");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::Conv2dConfig;

    /// The bf16 formats, whichever this CPU runs (the portable kernel computes the same products
    /// where it has not the instructions): features within cosine 0.999 of f32's on the parity
    /// fixture's three inputs, with bf16 weights (activations f32) and with bf16 pairs (the
    /// activations rounded to bf16 too, as AVX512_BF16 computes).
    #[test]
    fn both_bf16_formats_keep_a_cosine_of_0_999_to_f32() {
        let weights = crate::random_weights::googlenet_weights(1).unwrap();
        let vb = VarBuilder::from_tensors(weights.into_iter().collect(), DType::F32, &Device::Cpu);
        let reference = GoogLeNet::new_with(vb, BatchNormMode::Folded).unwrap();
        let x = crate::random_weights::input_batch(1, 3, &Device::Cpu).unwrap();
        let pixels = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        bf16_check::both_formats_keep_a_cosine_of_0_999(FEATURE_DIM, |format| {
            let net =
                FastGoogLeNet::from_reference_as(&reference, Precision::Bf16, format).unwrap();
            net.features_nchw_on(&pixels, (3, 224, 224), 2).unwrap()
        });
    }

    #[test]
    fn column_views_split_apart_and_overlapping_ones_are_refused() {
        // Two pixels of a 6-wide matrix: columns 0..2 and 2..6 of each.
        let mut m = vec![0f32; 12];
        let whole = View {
            stride: 6,
            ..View::dense(1, 1, 2, 6)
        };
        let [left, right] = ColumnsMut::split(&mut m, [whole.columns(0, 2), whole.columns(2, 4)]);
        // SAFETY: one slice at a time.
        unsafe {
            left.pixel(0, 0, 1).fill(1.0);
            right.pixel(0, 0, 0).fill(2.0);
        }
        assert_eq!(m, [0., 0., 2., 2., 2., 2., 1., 1., 0., 0., 0., 0.]);
        let overlap = std::panic::catch_unwind(move || {
            let mut m = vec![0f32; 12];
            ColumnsMut::split(&mut m, [whole.columns(0, 3), whole.columns(2, 4)]);
        });
        assert!(overlap.is_err(), "columns 0..3 and 2..6 overlap");
        let outside = std::panic::catch_unwind(move || {
            let mut m = vec![0f32; 11];
            ColumnsMut::of(&mut m, whole.columns(2, 4));
        });
        assert!(
            outside.is_err(),
            "the last pixel's columns end past the matrix"
        );
    }

    /// A branch's direct 3×3 conv (at 7 × 7, and branch3's at 14 × 14) gives the same bits for
    /// any number of images, and agrees with the Winograd conv; both read and write columns of one
    /// matrix.
    #[test]
    fn branch_3x3_direct_and_winograd_agree_on_column_views() {
        let (c_in, c_out) = (5, 6);
        let wave = |i: usize, f: f32| (i as f32 * f).sin();
        let w: Vec<f32> = (0..c_out * c_in * 9).map(|i| wave(i, 0.43) * 0.3).collect();
        let b: Vec<f32> = (0..c_out).map(|i| wave(i, 2.1) * 0.1).collect();
        let conv = Conv2d::new(
            Tensor::from_slice(&w, (c_out, c_in, 3, 3), &Device::Cpu).unwrap(),
            Some(Tensor::from_slice(&b, c_out, &Device::Cpu).unwrap()),
            Conv2dConfig {
                padding: 1,
                ..Default::default()
            },
        );
        let (direct, winograd) = (
            Branch3x3::new(&conv, true, Format::F32).unwrap(),
            Branch3x3::new(&conv, false, Format::F32).unwrap(),
        );
        // Three 7x7 images; columns 1..6 hold the input and 6..12 the output of a 13-wide matrix.
        let width = 13;
        let whole = View {
            stride: width,
            ..View::dense(3, 7, 7, width)
        };
        let fill: Vec<f32> = (0..whole.len()).map(|i| wave(i, 0.017)).collect();
        let run = |n: usize, branch: &Branch3x3| {
            let view = View { n, ..whole };
            let mut matrix = fill[..view.len()].to_vec();
            let mut scratch = BranchScratch::default();
            let (input, output) = (view.columns(1, c_in), view.columns(1 + c_in, c_out));
            branch.forward(&mut matrix, input, output, &mut scratch, 2);
            matrix
        };
        let (winograd, one, two) = (run(3, &winograd), run(1, &direct), run(2, &direct));
        let three = run(3, &direct);
        assert_eq!(
            three[..2 * 49 * width],
            two[..],
            "the direct conv of an image depends on the batch"
        );
        let image = 49 * width;
        for (i, (a, b)) in one
            .iter()
            .chain(&two)
            .zip(winograd[..image].iter().chain(&winograd[..2 * image]))
            .enumerate()
        {
            assert!((a - b).abs() < 1e-5, "value {i}: {a} vs {b}");
        }
        // Column 0 and the input columns are left as they were.
        for p in 0..3 * 49 {
            assert_eq!(
                winograd[p * width..p * width + 1 + c_in],
                fill[p * width..p * width + 1 + c_in]
            );
        }
    }
}
