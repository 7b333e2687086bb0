"""Runs the fast path's gemm micro-kernels on an emulated Intel Sapphire Rapids CPU (Bochs, through
the bochscpu package), so that the AVX-512 and AVX512_BF16 kernels are held to the definition on a
machine without those instructions, as the model crate's gemm test holds the kernels the machine has.

    python model/emulation/check_kernels.py target/debug/libtopomap_kernel_probe.so

The kernels run on this process's own memory: each page they touch (the library's code and data, the
operands, a stack) is mapped one to one into the emulated CPU's page tables. The products are compared
with a float64 reference of the same operands as the kernel's format rounds them (bf16 panels: B;
bf16 pairs: A and B), within 1e-5 · (1 + |c|), as in model/src/fast/gemm.rs: the AVX-512 kernel on f32
and on bf16 panels (also with rows of A in runs, as the stem reads them), and the AVX512_BF16 kernel on
bf16 pairs. The AVX-512 vectors of the element-wise loops (the Winograd transforms) are held to
float32 arithmetic, bit for bit.
"""

import ctypes
import os
import subprocess
import sys
import tempfile

import numpy as np

SHIM_ENV = "TOPOMAP_EMULATION_SHIM"


def reexec_with_shim():
    """bochscpu's wheel needs glibc 2.38's `__isoc23_*` functions: preload a shim that forwards them."""
    shim = os.path.join(tempfile.mkdtemp(prefix="topomap-emulation-"), "libshim.so")
    source = os.path.join(os.path.dirname(os.path.abspath(__file__)), "glibc_shim.c")
    subprocess.run(["cc", "-shared", "-fPIC", "-O2", "-o", shim, source], check=True)
    env = dict(os.environ, LD_PRELOAD=shim, **{SHIM_ENV: shim})
    os.execve(sys.executable, [sys.executable] + sys.argv, env)


try:
    import bochscpu
    import bochscpu.cpu
    import bochscpu.memory
except ImportError as err:
    if "__isoc23" in str(err) and SHIM_ENV not in os.environ:
        reexec_with_shim()
    raise

PAGE = bochscpu.memory.page_size()
SAPPHIRE_RAPIDS = 30  # Bochs's cpu.model index: AVX-512 and AVX512_BF16 (this build of Bochs has no AMX)
XCR0 = 0xE7  # x87, SSE, AVX, opmask, ZMM_Hi256, Hi16_ZMM

# The kernels of topomap_probe_run, the panel formats of topomap_probe_pack, and topomap_probe_vectors's
# AVX-512 kind.
AVX512, AVX512_BF16 = 0, 1
AVX512_VECTORS = 0
F32, BF16, BF16_PAIRS = 0, 1, 2


def choose_model(index):
    """Sets Bochs's `cpu.model` parameter before the CPU is made."""
    lib = ctypes.CDLL(bochscpu._bochscpu.__file__)
    lib.sim_get_param_enum.restype = ctypes.c_void_p
    param = lib.sim_get_param_enum(b"cpu.model")
    assert param, "bochscpu has no cpu.model parameter"
    setter = lib._ZN14bx_param_num_c3setEl  # bx_param_num_c::set(long)
    setter.argtypes = [ctypes.c_void_p, ctypes.c_long]
    setter(param, index)


class Emulator:
    """One emulated CPU that calls functions of this process on its memory."""

    def __init__(self, model):
        choose_model(model)
        self.session = bochscpu.Session()
        self.session.missing_page_handler = self._missing
        self.tables = bochscpu.memory.PageMapLevel4Table()
        self.mapped = {}  # host page → guest physical page
        self.next_gpa = 0x1000_0000
        self.stack = ctypes.create_string_buffer(1 << 20)
        # Returning lands here, on `hlt`, which is privileged in user mode: the #GP it raises ends a call.
        self.sentinel = ctypes.create_string_buffer(b"\xf4" * 64)
        self.map(ctypes.addressof(self.stack), len(self.stack))
        self.map(ctypes.addressof(self.sentinel), len(self.sentinel))

    @staticmethod
    def _missing(gpa):
        raise RuntimeError(f"the emulated CPU read unmapped guest memory {gpa:#x}")

    def map(self, address, size):
        """Maps the host pages of `size` bytes at `address` at the same virtual addresses."""
        for page in range(address // PAGE * PAGE, address + size, PAGE):
            if page not in self.mapped:
                self.tables.insert(page, self.next_gpa, 1)
                bochscpu.memory.page_insert(self.next_gpa, page)
                self.mapped[page] = self.next_gpa
                self.next_gpa += PAGE

    def map_library(self, path):
        """Every mapping of the shared library at `path`, and the anonymous one after it (its .bss)."""
        name = os.path.realpath(path)
        follows = False
        for line in open("/proc/self/maps"):
            fields = line.split()
            low, high = (int(x, 16) for x in fields[0].split("-"))
            mine = len(fields) > 5 and os.path.realpath(fields[5]) == name
            if mine or (follows and len(fields) == 5 and "r" in fields[1]):
                self.map(low, high - low)
            follows = mine

    def call(self, function, *args):
        """Calls `function` (a ctypes function of a mapped library) with integer arguments."""
        pml4 = self.next_gpa + 0x100_0000
        for hva, gpa in self.tables.commit(pml4):
            bochscpu.memory.page_insert(gpa, hva)
        state = bochscpu.State()
        bochscpu.cpu.set_long_mode(state)
        state.cr3 = pml4
        state.cr4 = state.cr4 | (1 << 9) | (1 << 10) | (1 << 18)  # OSFXSR, OSXMMEXCPT, OSXSAVE
        state.xcr0 = XCR0
        state.mxcsr = 0x1F80  # every floating-point exception masked, round to nearest
        top = ctypes.addressof(self.stack) + len(self.stack) - 256
        rsp = top - top % 16 - 8  # as after a call: rsp + 8 aligned to 16
        sentinel = ctypes.addressof(self.sentinel)
        ctypes.c_uint64.from_address(rsp).value = sentinel
        for i, value in enumerate(args[6:]):
            ctypes.c_uint64.from_address(rsp + 8 * (i + 1)).value = value
        for register, value in zip(["rdi", "rsi", "rdx", "rcx", "r8", "r9"], args):
            setattr(state, register, value)
        state.rsp = rsp
        state.rip = ctypes.cast(function, ctypes.c_void_p).value
        code = bochscpu.Segment()
        code.present, code.selector, code.base, code.limit, code.attr = True, 0x33, 0, 0xFFFF_FFFF, 0x22FB
        data = bochscpu.Segment()
        data.present, data.selector, data.base, data.limit, data.attr = True, 0x2B, 0, 0xFFFF_FFFF, 0xCF3
        state.cs = code
        state.ds = state.ss = state.es = state.fs = state.gs = data
        self.session.cpu.state = state
        fault = []

        def on_exception(session, cpu, vector, error):
            if not (vector == 13 and session.cpu.rip - sentinel in (0, 1)):
                fault.append((vector, error, session.cpu.rip, session.cpu.cr2))
            session.stop()

        hook = bochscpu.Hook()
        hook.exception = on_exception
        self.session.run([hook])
        if fault:
            vector, error, rip, cr2 = fault[0]
            code = ctypes.string_at(rip, 8).hex() if (rip // PAGE * PAGE) in self.mapped else "?"
            raise RuntimeError(f"exception {vector} (error {error}) at {rip:#x}: {code} (cr2 {cr2:#x})")


def bf16(x):
    """x rounded to the nearest bf16 (ties to even), as float32."""
    bits = np.asarray(x, np.float32).view(np.uint32).astype(np.uint64)
    rounded = (bits + 0x7FFF + ((bits >> 16) & 1)) >> 16 << 16
    return rounded.astype(np.uint32).view(np.float32)


def val(i):
    return ((i * 7919 % 29).astype(np.float32) - 14.0) / 8.0


def check(emulator, probe, isa, fmt, rows, k, n, relu, runs=None):
    """One product; with `runs` = (length, stride, lda), A's rows are in runs, as the stem reads them."""
    lda, ldc, offset = k + 3, n + 5, 2
    run_len, run_stride = 0, 0
    span = k
    if runs:
        run_len, run_stride, lda = runs
        span = (k - 1) // run_len * run_stride + (k - 1) % run_len + 1
    i = np.arange((rows - 1) * lda + span)
    a = (val(i) + np.sin(i * 0.91).astype(np.float32) / 64).astype(np.float32)
    # Row r's floats: a[r·lda + run·stride + within], run by run.
    index = np.arange(rows)[:, None] * lda + np.arange(k)[None, :]
    if runs:
        kk = np.arange(k)
        index = np.arange(rows)[:, None] * lda + (kk // run_len * run_stride + kk % run_len)[None, :]
    j = np.arange(k * n)
    b = (val(j + 11) + np.sin(j * 0.37).astype(np.float32) / 64).astype(np.float32)
    bias = val(np.arange(n) + 3)
    c = np.full(offset + rows * ldc, 99.0, np.float32)
    handle = probe.topomap_probe_pack(b.ctypes.data, k, n, fmt)
    memory = (ctypes.c_size_t * 3)()
    probe.topomap_probe_memory(handle, memory)
    emulator.map(handle, memory[0])
    emulator.map(memory[1], memory[2])
    for array in (a, c, bias):
        emulator.map(array.ctypes.data, array.nbytes)
    out = c.ctypes.data + 4 * offset
    emulator.call(probe.topomap_probe_run, isa, handle, rows, a.ctypes.data, lda, out, ldc,
                  bias.ctypes.data if relu else 0, run_len, run_stride)
    probe.topomap_probe_free(handle)

    ra = a[index].astype(np.float64)
    rb = b.reshape(k, n).astype(np.float64)
    if fmt != F32:
        rb = bf16(b).reshape(k, n).astype(np.float64)
    if fmt == BF16_PAIRS:
        ra = bf16(a)[index].astype(np.float64)
    want = ra @ rb
    if relu:
        want = np.maximum(want + bias, 0.0)
    got = c[offset:].reshape(rows, ldc)
    assert (c[:offset] == 99.0).all(), "wrote before C"
    assert (got[:, n:] == 99.0).all(), "wrote past n"
    err = np.abs(got[:, :n] - want) - 1e-5 * (1 + np.abs(want))
    worst = np.unravel_index(np.argmax(err), err.shape)
    if os.environ.get("TOPOMAP_EMULATION_DEBUG"):
        np.set_printoptions(linewidth=200, precision=3, suppress=True)
        print("bad (row, col):", np.argwhere(err >= 0)[:40].tolist())
        print("got rows 0, 12:", got[[0, rows - 1], :min(n, 4)], "want rows 0, 11, 12:", want[[0, min(rows - 2, 11), rows - 1], :min(n, 4)])
    assert err.max() < 0, (
        f"{rows}x{k}x{n} isa {isa} format {fmt} relu {relu}: C{worst} = {got[worst]} vs {want[worst]}"
    )


def check_vectors(emulator, probe):
    """The AVX-512 vector kind's add, sub, mul and max of 16 lanes against numpy's float32, bit for bit."""
    lanes = np.arange(16, dtype=np.float32)
    a = ((lanes - 7.5) / 3).astype(np.float32)
    b = ((5 - lanes) * np.float32(0.7)).astype(np.float32)
    out = np.full(64, np.nan, np.float32)
    for array in (a, b, out):
        emulator.map(array.ctypes.data, array.nbytes)
    emulator.call(probe.topomap_probe_vectors, AVX512_VECTORS, a.ctypes.data, b.ctypes.data, out.ctypes.data)
    want = np.stack([a + b, a - b, a * b, np.maximum(a, b)]).astype(np.float32)
    got = out.reshape(4, 16)
    assert (got.view(np.uint32) == want.view(np.uint32)).all(), f"AVX-512 vectors: {got} vs {want}"


def libc_path():
    """The C library this process runs, as /proc/self/maps names it."""
    for line in open("/proc/self/maps"):
        fields = line.split()
        if len(fields) > 5 and os.path.basename(fields[5]).startswith("libc.so"):
            return fields[5]
    raise RuntimeError("no libc mapping")


def main():
    library = sys.argv[1] if len(sys.argv) > 1 else "target/debug/libtopomap_kernel_probe.so"
    probe = ctypes.CDLL(os.path.abspath(library))
    probe.topomap_probe_pack.restype = ctypes.c_void_p
    probe.topomap_probe_pack.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_uint32]
    probe.topomap_probe_memory.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    probe.topomap_probe_free.argtypes = [ctypes.c_void_p]
    emulator = Emulator(SAPPHIRE_RAPIDS)
    emulator.map_library(library)
    # memset and memcpy, which the kernels' Rust calls
    emulator.map_library(libc_path())
    # The gemm test's sizes: short row blocks and panels, strides, k and rows past the kernels' blocks,
    # an odd k, more than one slab of bf16 pairs.
    sizes = [(1, 1, 1), (13, 5, 33), (25, 17, 48), (7, 64, 100), (40, 3, 8), (24, 67, 40), (110, 600, 50),
             (13, 2101, 40)]
    runs = 0
    kernels = [
        (AVX512, F32, "AVX-512, f32"),
        (AVX512, BF16, "AVX-512, bf16 widened to f32"),
        (AVX512_BF16, BF16_PAIRS, "AVX512_BF16, bf16 pairs"),
    ]
    for isa, fmt, name in kernels:
        for rows, k, n in sizes:
            for relu in (False, True):
                check(emulator, probe, isa, fmt, rows, k, n, relu)
                runs += 1
        print(f"{name}: {len(sizes) * 2} products match the definition")
    # Rows in runs, as the stem reads its padded image: 7 runs of 21 floats (its k) 700 apart, rows
    # 6 floats apart (so they overlap), on the kernels that read them.
    for isa, fmt, name in kernels[:2]:
        for rows, n in [(13, 70), (112, 64)]:
            check(emulator, probe, isa, fmt, rows, 147, n, True, runs=(21, 700, 6))
            runs += 1
        print(f"{name}: 2 products of rows in runs match the definition")
    check_vectors(emulator, probe)
    print("AVX-512 vectors: add, sub, mul and max of 16 lanes match float32")
    print(f"ok: {runs} products and the vectors on an emulated Sapphire Rapids")


if __name__ == "__main__":
    main()
