//! A restricted pickle machine: enough of protocols 2–5 (and Python 2's byte strings) to read a torch
//! `state_dict`, and nothing more.
//!
//! It never imports or calls anything. `GLOBAL` resolves a name against a fixed allow-list (OrderedDict, the
//! tensor rebuild functions, the storage types) and anything else is [`Error::ForbiddenGlobal`]; `REDUCE` on an
//! allowed global builds the corresponding Rust value directly. Objects live in an arena and refer to each
//! other by index, so a hostile stream cannot build a structure whose drop recurses, and cycles are harmless.
//! Every length read from the stream is checked against the bytes that remain before anything is allocated,
//! and the stack, memo and object count are bounded.

use std::collections::HashMap;
use std::path::Path;

use crate::{Dtype, Error};

/// Index of a value in the arena.
pub(crate) type Id = u32;

/// Most values on the stack at once; a state_dict pickle needs a handful.
const MAX_STACK: usize = 1 << 20;
/// Most objects (arena values, container elements, tensor dimensions) one pickle may create.
const MAX_OBJECTS: usize = 1 << 23;
/// Objects always allowed on top of one per byte of input. torch's pickles create fewer than one object per two
/// bytes, while a hostile stream can create many per byte (a memoized tuple repeated in tensor sizes), so the
/// arena stays proportional to the file.
const OBJECTS_SLACK: usize = 4096;
/// Longest LONG4 integer accepted, in bytes; torch writes at most 10 (the magic number).
const MAX_LONG_BYTES: usize = 64;

/// The globals a state_dict pickle may name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Global {
    /// `collections.OrderedDict`
    OrderedDict,
    /// `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks[, metadata])`
    RebuildTensorV2,
    /// `torch._utils._rebuild_tensor(storage, offset, size, stride)` (torch < 1.0)
    RebuildTensor,
    /// `torch._utils._rebuild_parameter(tensor, requires_grad, hooks)`
    RebuildParameter,
    /// `torch.FloatStorage` and friends, only ever passed to a persistent id.
    StorageType(Dtype),
}

/// A window of a storage record: `numel` elements of `dtype` starting `offset` elements into record `key`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct StorageRef {
    pub key: String,
    pub dtype: Dtype,
    pub offset: u64,
    pub numel: u64,
}

/// A strided view of a storage, as `_rebuild_tensor_v2` receives it (offsets and strides in elements).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct TensorRef {
    pub storage: StorageRef,
    pub offset: u64,
    pub size: Vec<u64>,
    pub stride: Vec<u64>,
}

/// An unpickled value.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Value {
    None,
    Bool(bool),
    Int(i64),
    /// An integer wider than 64 bits: little-endian two's complement, minimal length.
    BigInt(Vec<u8>),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Id>),
    List(Vec<Id>),
    /// Insertion-ordered entries, as SETITEM(S) appended them.
    Dict(Vec<(Id, Id)>),
    Global(Global),
    Storage(Box<StorageRef>),
    Tensor(Box<TensorRef>),
}

impl Value {
    /// A short name of the value's type for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) | Value::BigInt(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::Tuple(_) => "tuple",
            Value::List(_) => "list",
            Value::Dict(_) => "dict",
            Value::Global(_) => "global",
            Value::Storage(_) => "storage",
            Value::Tensor(_) => "tensor",
        }
    }
}

/// All values one pickle created; `root` is what STOP returned.
#[derive(Debug)]
pub(crate) struct Pickle {
    values: Vec<Value>,
    pub root: Id,
    /// Position just after the STOP opcode in the input slice.
    pub end: usize,
}

impl Pickle {
    pub fn get(&self, id: Id) -> &Value {
        &self.values[id as usize]
    }
}

/// Read access to the values created so far, for the persistent-id callback.
pub(crate) struct Arena<'v>(&'v [Value]);

impl Arena<'_> {
    pub fn get(&self, id: Id) -> &Value {
        &self.0[id as usize]
    }

    /// A string (Python 3 `str`, or Python 2 `str` pickled as bytes that are valid UTF-8).
    pub fn str(&self, id: Id) -> Option<&str> {
        match self.get(id) {
            Value::Str(s) => Some(s),
            Value::Bytes(b) => std::str::from_utf8(b).ok(),
            _ => None,
        }
    }

    pub fn int(&self, id: Id) -> Option<i64> {
        match self.get(id) {
            Value::Int(i) => Some(*i),
            _ => None,
        }
    }

    pub fn tuple(&self, id: Id) -> Option<&[Id]> {
        match self.get(id) {
            Value::Tuple(items) => Some(items),
            _ => None,
        }
    }
}

/// Called for each BINPERSID with the persistent id's value; returns the storage it names.
pub(crate) type PersistentLoad<'f> = dyn FnMut(&Arena<'_>, Id) -> Result<StorageRef, String> + 'f;

/// Runs the pickle that starts at `data[start]` up to its STOP opcode.
///
/// `base` is added to positions in error messages (the offset of `data` in the file).
pub(crate) fn unpickle(
    path: &Path,
    data: &[u8],
    start: usize,
    base: u64,
    persistent_load: &mut PersistentLoad<'_>,
) -> Result<Pickle, Error> {
    let mut m = Machine {
        path,
        data,
        pos: start,
        op_pos: start,
        base,
        values: Vec::new(),
        objects: 0,
        max_objects: MAX_OBJECTS.min(
            data.len()
                .saturating_sub(start)
                .saturating_add(OBJECTS_SLACK),
        ),
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        op: None,
    };
    let root = m.run(persistent_load)?;
    Ok(Pickle {
        values: m.values,
        root,
        end: m.pos,
    })
}

struct Machine<'a> {
    path: &'a Path,
    data: &'a [u8],
    pos: usize,
    /// Position of the opcode being executed, for errors.
    op_pos: usize,
    base: u64,
    values: Vec<Value>,
    objects: usize,
    /// [`MAX_OBJECTS`], or fewer for a short input: one per byte from the pickle's start to the file's end,
    /// plus [`OBJECTS_SLACK`].
    max_objects: usize,
    stack: Vec<Id>,
    /// Stack lengths at each MARK.
    marks: Vec<usize>,
    memo: HashMap<u32, Id>,
    /// The opcode being executed, named in errors; `None` before the first one is read.
    op: Option<u8>,
}

/// The pickletools name of an opcode this machine knows, for error messages.
fn opcode_name(op: u8) -> Option<&'static str> {
    Some(match op {
        0x80 => "PROTO",
        0x95 => "FRAME",
        b'.' => "STOP",
        b'(' => "MARK",
        b'0' => "POP",
        b'1' => "POP_MARK",
        b'2' => "DUP",
        b'N' => "NONE",
        0x88 => "NEWTRUE",
        0x89 => "NEWFALSE",
        b'J' => "BININT",
        b'K' => "BININT1",
        b'M' => "BININT2",
        0x8a => "LONG1",
        0x8b => "LONG4",
        b'G' => "BINFLOAT",
        0x8c => "SHORT_BINUNICODE",
        b'X' => "BINUNICODE",
        0x8d => "BINUNICODE8",
        b'U' => "SHORT_BINSTRING",
        b'C' => "SHORT_BINBYTES",
        b'T' => "BINSTRING",
        b'B' => "BINBYTES",
        0x8e => "BINBYTES8",
        b')' => "EMPTY_TUPLE",
        b't' => "TUPLE",
        0x85 => "TUPLE1",
        0x86 => "TUPLE2",
        0x87 => "TUPLE3",
        b']' => "EMPTY_LIST",
        b'l' => "LIST",
        b'a' => "APPEND",
        b'e' => "APPENDS",
        b'}' => "EMPTY_DICT",
        b'd' => "DICT",
        b's' => "SETITEM",
        b'u' => "SETITEMS",
        b'c' => "GLOBAL",
        0x93 => "STACK_GLOBAL",
        b'R' => "REDUCE",
        b'b' => "BUILD",
        b'Q' => "BINPERSID",
        b'q' => "BINPUT",
        b'r' => "LONG_BINPUT",
        0x94 => "MEMOIZE",
        b'h' => "BINGET",
        b'j' => "LONG_BINGET",
        _ => return None,
    })
}

impl<'a> Machine<'a> {
    fn err(&self, reason: impl Into<String>) -> Error {
        let reason = reason.into();
        let reason = match self.op.and_then(opcode_name) {
            Some(name) => format!("{name}: {reason}"),
            None => reason,
        };
        Error::Pickle {
            path: self.path.into(),
            offset: self.base + self.op_pos as u64,
            reason,
        }
    }

    fn limit(&self, what: impl Into<String>) -> Error {
        Error::Limit {
            path: self.path.into(),
            offset: self.base + self.op_pos as u64,
            what: what.into(),
        }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], Error> {
        let left = self.data.len() - self.pos;
        if n > left {
            return Err(self.err(format!("truncated: {what} needs {n} bytes, {left} left")));
        }
        let bytes = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    fn u8(&mut self, what: &str) -> Result<u8, Error> {
        Ok(self.take(1, what)?[0])
    }

    fn u16(&mut self, what: &str) -> Result<u16, Error> {
        Ok(u16::from_le_bytes(
            self.take(2, what)?.try_into().expect("2 bytes"),
        ))
    }

    fn u32(&mut self, what: &str) -> Result<u32, Error> {
        Ok(u32::from_le_bytes(
            self.take(4, what)?.try_into().expect("4 bytes"),
        ))
    }

    fn u64(&mut self, what: &str) -> Result<u64, Error> {
        Ok(u64::from_le_bytes(
            self.take(8, what)?.try_into().expect("8 bytes"),
        ))
    }

    /// A length read from the stream, usable only if that many bytes follow.
    fn len_prefixed(&mut self, len: u64, what: &str) -> Result<&'a [u8], Error> {
        let n = usize::try_from(len)
            .map_err(|_| self.err(format!("{what}: length {len} too large")))?;
        self.take(n, what)
    }

    fn line(&mut self, what: &str) -> Result<&'a str, Error> {
        let rest = &self.data[self.pos..];
        let Some(n) = rest.iter().position(|&b| b == b'\n') else {
            return Err(self.err(format!("truncated: {what} has no terminating newline")));
        };
        let line = &rest[..n];
        self.pos += n + 1;
        std::str::from_utf8(line).map_err(|_| self.err(format!("{what} is not UTF-8")))
    }

    fn count(&mut self, n: usize) -> Result<(), Error> {
        self.objects += n;
        if self.objects > self.max_objects {
            return Err(self.limit(format!(
                "more than {} objects (one per byte from the pickle to the end of the file, plus \
                 {OBJECTS_SLACK})",
                self.max_objects
            )));
        }
        Ok(())
    }

    fn alloc(&mut self, v: Value) -> Result<Id, Error> {
        self.count(1)?;
        let id = self.values.len() as Id;
        self.values.push(v);
        Ok(id)
    }

    fn push(&mut self, id: Id) -> Result<(), Error> {
        if self.stack.len() >= MAX_STACK {
            return Err(self.limit(format!("stack deeper than {MAX_STACK}")));
        }
        self.stack.push(id);
        Ok(())
    }

    fn push_new(&mut self, v: Value) -> Result<(), Error> {
        let id = self.alloc(v)?;
        self.push(id)
    }

    fn pop(&mut self) -> Result<Id, Error> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow"));
        }
        Ok(self.stack.pop().expect("checked non-empty"))
    }

    fn top(&self) -> Result<Id, Error> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow"));
        }
        Ok(*self.stack.last().expect("checked non-empty"))
    }

    /// Everything pushed since the last MARK, removing the mark.
    fn pop_mark(&mut self) -> Result<Vec<Id>, Error> {
        let Some(mark) = self.marks.pop() else {
            return Err(self.err("no MARK on the stack"));
        };
        Ok(self.stack.split_off(mark))
    }

    fn memo_get(&mut self, key: u32) -> Result<(), Error> {
        match self.memo.get(&key) {
            Some(&id) => self.push(id),
            None => Err(self.err(format!("memo entry {key} was never stored"))),
        }
    }

    fn memo_put(&mut self, key: u32) -> Result<(), Error> {
        let id = self.top()?;
        self.count(1)?;
        self.memo.insert(key, id);
        Ok(())
    }

    fn string(&mut self, bytes: &[u8]) -> Result<(), Error> {
        let s = std::str::from_utf8(bytes).map_err(|_| self.err("string is not UTF-8"))?;
        self.push_new(Value::Str(s.to_owned()))
    }

    fn long(&mut self, bytes: &[u8]) -> Result<(), Error> {
        let negative = bytes.last().is_some_and(|&b| b & 0x80 != 0);
        let fill = if negative { 0xff } else { 0 };
        // Minimal two's complement: drop high fill bytes while the sign stays the same.
        let mut n = bytes.len();
        while n > 1 && bytes[n - 1] == fill && (bytes[n - 2] & 0x80 != 0) == negative {
            n -= 1;
        }
        let bytes = &bytes[..n];
        let v = if bytes.len() <= 8 {
            let mut full = [fill; 8];
            full[..bytes.len()].copy_from_slice(bytes);
            Value::Int(i64::from_le_bytes(full))
        } else {
            Value::BigInt(bytes.to_vec())
        };
        self.push_new(v)
    }

    fn global(&mut self, module: &str, name: &str) -> Result<(), Error> {
        let g = match (module, name) {
            ("collections", "OrderedDict") => Global::OrderedDict,
            ("torch._utils", "_rebuild_tensor_v2") => Global::RebuildTensorV2,
            ("torch._utils", "_rebuild_tensor") => Global::RebuildTensor,
            ("torch._utils", "_rebuild_parameter") => Global::RebuildParameter,
            ("torch", storage) if Dtype::from_torch_storage(storage).is_some() => {
                Global::StorageType(Dtype::from_torch_storage(storage).expect("checked"))
            }
            _ => {
                return Err(Error::ForbiddenGlobal {
                    path: self.path.into(),
                    offset: self.base + self.op_pos as u64,
                    module: module.into(),
                    name: name.into(),
                })
            }
        };
        self.push_new(Value::Global(g))
    }

    fn reduce(&mut self, callable: Id, args: Id) -> Result<Value, Error> {
        let Value::Global(g) = self.values[callable as usize] else {
            return Err(self.err(format!(
                "REDUCE on a {}, not an allowed global",
                self.values[callable as usize].kind()
            )));
        };
        let arena = Arena(&self.values);
        let Some(args) = arena.tuple(args) else {
            return Err(self.err(format!(
                "REDUCE arguments are a {}, not a tuple",
                arena.get(args).kind()
            )));
        };
        match g {
            Global::OrderedDict if args.is_empty() => Ok(Value::Dict(Vec::new())),
            Global::OrderedDict => Err(self.err("OrderedDict called with arguments")),
            Global::RebuildTensorV2 | Global::RebuildTensor => rebuild_tensor(&arena, args)
                .map(|t| Value::Tensor(Box::new(t)))
                .map_err(|e| self.err(e)),
            Global::RebuildParameter => match args.first().map(|&a| arena.get(a)) {
                Some(t @ Value::Tensor(_)) => Ok(t.clone()),
                _ => Err(self.err("_rebuild_parameter: first argument is not a tensor")),
            },
            Global::StorageType(_) => Err(self.err("a storage type cannot be called")),
        }
    }

    fn run(&mut self, persistent_load: &mut PersistentLoad<'_>) -> Result<Id, Error> {
        loop {
            self.op_pos = self.pos;
            self.op = None;
            let op = self.u8("opcode")?;
            self.op = Some(op);
            match op {
                0x80 => {
                    let v = self.u8("PROTO")?;
                    if v > 5 {
                        return Err(
                            self.err(format!("pickle protocol {v} is not supported (0–5 are)"))
                        );
                    }
                }
                0x95 => {
                    self.u64("FRAME")?;
                }
                b'.' => {
                    let root = self.pop()?;
                    return Ok(root);
                }
                b'(' => {
                    if self.marks.len() >= MAX_STACK {
                        return Err(self.limit(format!("more than {MAX_STACK} nested MARKs")));
                    }
                    self.marks.push(self.stack.len());
                }
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let id = self.top()?;
                    self.push(id)?;
                }
                b'N' => self.push_new(Value::None)?,
                0x88 => self.push_new(Value::Bool(true))?,
                0x89 => self.push_new(Value::Bool(false))?,
                b'J' => {
                    let v = self.u32("BININT")? as i32;
                    self.push_new(Value::Int(v.into()))?
                }
                b'K' => {
                    let v = self.u8("BININT1")?;
                    self.push_new(Value::Int(v.into()))?
                }
                b'M' => {
                    let v = self.u16("BININT2")?;
                    self.push_new(Value::Int(v.into()))?
                }
                0x8a => {
                    let n = self.u8("LONG1")?;
                    let bytes = self.take(n.into(), "LONG1")?;
                    self.long(bytes)?;
                }
                0x8b => {
                    let n = self.u32("LONG4")? as usize;
                    if n > MAX_LONG_BYTES {
                        return Err(
                            self.limit(format!("LONG4 of {n} bytes (at most {MAX_LONG_BYTES})"))
                        );
                    }
                    let bytes = self.take(n, "LONG4")?;
                    self.long(bytes)?;
                }
                b'G' => {
                    let v =
                        f64::from_be_bytes(self.take(8, "BINFLOAT")?.try_into().expect("8 bytes"));
                    self.push_new(Value::Float(v))?
                }
                0x8c => {
                    let n = self.u8("SHORT_BINUNICODE")?;
                    let bytes = self.take(n.into(), "SHORT_BINUNICODE")?;
                    self.string(bytes)?;
                }
                b'X' => {
                    let n = self.u32("BINUNICODE")?;
                    let bytes = self.len_prefixed(n.into(), "BINUNICODE")?;
                    self.string(bytes)?;
                }
                0x8d => {
                    let n = self.u64("BINUNICODE8")?;
                    let bytes = self.len_prefixed(n, "BINUNICODE8")?;
                    self.string(bytes)?;
                }
                // Python 2 `str`: bytes, read as text where the machine expects a string.
                b'U' | b'C' => {
                    let n = self.u8("SHORT_BINSTRING")?;
                    let bytes = self.take(n.into(), "SHORT_BINSTRING")?;
                    self.push_new(Value::Bytes(bytes.to_vec()))?
                }
                b'T' | b'B' => {
                    let n = self.u32("BINSTRING")?;
                    let bytes = self.len_prefixed(n.into(), "BINSTRING")?;
                    self.push_new(Value::Bytes(bytes.to_vec()))?
                }
                0x8e => {
                    let n = self.u64("BINBYTES8")?;
                    let bytes = self.len_prefixed(n, "BINBYTES8")?;
                    self.push_new(Value::Bytes(bytes.to_vec()))?
                }
                b')' => self.push_new(Value::Tuple(Vec::new()))?,
                b't' => {
                    let items = self.pop_mark()?;
                    self.push_new(Value::Tuple(items))?
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push_new(Value::Tuple(items))?
                }
                b']' => self.push_new(Value::List(Vec::new()))?,
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push_new(Value::List(items))?
                }
                b'a' => {
                    let item = self.pop()?;
                    self.append(vec![item])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.append(items)?;
                }
                b'}' => self.push_new(Value::Dict(Vec::new()))?,
                b'd' => {
                    let items = self.pop_mark()?;
                    let dict = self.alloc(Value::Dict(Vec::new()))?;
                    self.set_items(dict, items)?;
                    self.push(dict)?;
                }
                b's' => {
                    let value = self.pop()?;
                    let key = self.pop()?;
                    let dict = self.top()?;
                    self.set_items(dict, vec![key, value])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let dict = self.top()?;
                    self.set_items(dict, items)?;
                }
                b'c' => {
                    let module = self.line("GLOBAL module")?;
                    let name = self.line("GLOBAL name")?;
                    self.global(module, name)?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let arena = Arena(&self.values);
                    let (Some(module), Some(name)) = (arena.str(module), arena.str(name)) else {
                        return Err(self.err("STACK_GLOBAL operands are not strings"));
                    };
                    let (module, name) = (module.to_owned(), name.to_owned());
                    self.global(&module, &name)?;
                }
                b'R' => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = self.reduce(callable, args)?;
                    // A tensor owns copies of its size and stride, which a memoized tuple lets the stream
                    // repeat for a few bytes each.
                    if let Value::Tensor(t) = &v {
                        self.count(t.size.len() + t.stride.len())?;
                    }
                    self.push_new(v)?;
                }
                b'b' => {
                    // OrderedDict's state is its `_metadata` attribute (module versions), which a converter
                    // does not need; state on anything else means an object this reader does not know.
                    let state = self.pop()?;
                    let target = self.top()?;
                    if !matches!(self.values[target as usize], Value::Dict(_)) {
                        return Err(self.err(format!(
                            "BUILD with a {} state on a {}",
                            self.values[state as usize].kind(),
                            self.values[target as usize].kind()
                        )));
                    }
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let storage = persistent_load(&Arena(&self.values), pid)
                        .map_err(|e| self.err(format!("persistent id: {e}")))?;
                    self.push_new(Value::Storage(Box::new(storage)))?;
                }
                b'q' => {
                    let k = self.u8("BINPUT")?;
                    self.memo_put(k.into())?;
                }
                b'r' => {
                    let k = self.u32("LONG_BINPUT")?;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = u32::try_from(self.memo.len()).map_err(|_| self.limit("memo size"))?;
                    self.memo_put(k)?;
                }
                b'h' => {
                    let k = self.u8("BINGET")?;
                    self.memo_get(k.into())?;
                }
                b'j' => {
                    let k = self.u32("LONG_BINGET")?;
                    self.memo_get(k)?;
                }
                other => {
                    return Err(self.err(format!(
                        "opcode 0x{other:02x} ({:?}) is not supported by this restricted reader",
                        char::from(other)
                    )))
                }
            }
        }
    }

    fn append(&mut self, items: Vec<Id>) -> Result<(), Error> {
        let list = self.top()?;
        self.count(items.len())?;
        match &mut self.values[list as usize] {
            Value::List(v) => {
                v.extend(items);
                Ok(())
            }
            other => {
                let kind = other.kind();
                Err(self.err(format!("APPEND to a {kind}, not a list")))
            }
        }
    }

    fn set_items(&mut self, dict: Id, items: Vec<Id>) -> Result<(), Error> {
        if !items.len().is_multiple_of(2) {
            return Err(self.err("SETITEMS with an odd number of items"));
        }
        self.count(items.len() / 2)?;
        match &mut self.values[dict as usize] {
            Value::Dict(d) => {
                d.extend(items.chunks_exact(2).map(|kv| (kv[0], kv[1])));
                Ok(())
            }
            other => {
                let kind = other.kind();
                Err(self.err(format!("SETITEM on a {kind}, not a dict")))
            }
        }
    }
}

/// `_rebuild_tensor_v2(storage, storage_offset, size, stride, ...)`: the trailing arguments (requires_grad,
/// backward hooks, metadata) do not affect the values and are ignored.
fn rebuild_tensor(arena: &Arena<'_>, args: &[Id]) -> Result<TensorRef, String> {
    if args.len() < 4 {
        return Err(format!(
            "tensor rebuild with {} arguments, expected at least 4",
            args.len()
        ));
    }
    let Value::Storage(storage) = arena.get(args[0]) else {
        return Err(format!(
            "tensor rebuild: first argument is a {}, not a storage",
            arena.get(args[0]).kind()
        ));
    };
    let offset = non_negative(arena, args[1], "storage offset")?;
    let dims = |id: Id, what: &str| -> Result<Vec<u64>, String> {
        let Some(items) = arena.tuple(id) else {
            return Err(format!(
                "tensor {what} is a {}, not a tuple",
                arena.get(id).kind()
            ));
        };
        items
            .iter()
            .map(|&i| non_negative(arena, i, what))
            .collect()
    };
    let size = dims(args[2], "size")?;
    let stride = dims(args[3], "stride")?;
    if size.len() != stride.len() {
        return Err(format!(
            "tensor size {size:?} and stride {stride:?} differ in length"
        ));
    }
    Ok(TensorRef {
        storage: (**storage).clone(),
        offset,
        size,
        stride,
    })
}

fn non_negative(arena: &Arena<'_>, id: Id, what: &str) -> Result<u64, String> {
    match arena.get(id) {
        Value::Int(i) if *i >= 0 => Ok(*i as u64),
        Value::Int(i) => Err(format!("negative {what} {i}")),
        other => Err(format!("{what} is a {}, not an int", other.kind())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(bytes: &[u8]) -> Result<Pickle, Error> {
        unpickle(Path::new("t.pkl"), bytes, 0, 0, &mut |_: &Arena<'_>, _| {
            Err("no storages here".into())
        })
    }

    #[test]
    fn integers_and_containers() {
        // PROTO 2; MARK; BININT1 7; BININT2 1001; BININT -2; LONG1 of 0x8000_0000_0000_0000 (9 bytes, positive);
        // TUPLE; STOP
        let mut p = vec![0x80, 2, b'(', b'K', 7, b'M', 0xe9, 0x03, b'J'];
        p.extend((-2i32).to_le_bytes());
        p.extend([0x8a, 9, 0, 0, 0, 0, 0, 0, 0, 0x80, 0]);
        p.extend([b't', b'.']);
        let pk = run(&p).unwrap();
        let Value::Tuple(items) = pk.get(pk.root) else {
            panic!()
        };
        let vals: Vec<_> = items.iter().map(|&i| pk.get(i).clone()).collect();
        assert_eq!(
            vals,
            vec![
                Value::Int(7),
                Value::Int(1001),
                Value::Int(-2),
                Value::BigInt(vec![0, 0, 0, 0, 0, 0, 0, 0x80, 0])
            ]
        );
        assert_eq!(pk.end, p.len());
    }

    #[test]
    fn long1_negative_fits_i64() {
        // LONG1 [0xff, 0xff] is -1 in two's complement.
        let pk = run(&[0x80, 2, 0x8a, 2, 0xff, 0xff, b'.']).unwrap();
        assert_eq!(pk.get(pk.root), &Value::Int(-1));
    }

    #[test]
    fn memo_shares_one_list() {
        // EMPTY_LIST; BINPUT 0; POP; BINGET 0; BININT1 5; APPEND; POP; BINGET 0; STOP → [5]
        let pk = run(&[
            0x80, 2, b']', b'q', 0, b'0', b'h', 0, b'K', 5, b'a', b'0', b'h', 0, b'.',
        ])
        .unwrap();
        let Value::List(items) = pk.get(pk.root) else {
            panic!()
        };
        assert_eq!(items.len(), 1);
        assert_eq!(pk.get(items[0]), &Value::Int(5));
    }

    #[test]
    fn forbidden_global_is_named() {
        let err = run(b"\x80\x02cposix\nsystem\nq\x00.").unwrap_err();
        match err {
            Error::ForbiddenGlobal {
                module,
                name,
                offset,
                ..
            } => {
                assert_eq!(
                    (module.as_str(), name.as_str(), offset),
                    ("posix", "system", 2)
                );
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn stack_global_is_checked_too() {
        let err = run(b"\x80\x04\x8c\x08builtins\x8c\x04eval\x93.").unwrap_err();
        assert!(
            matches!(err, Error::ForbiddenGlobal { ref name, .. } if name == "eval"),
            "{err}"
        );
    }

    #[test]
    fn malformed_streams_are_errors() {
        for (bytes, needle) in [
            (&b""[..], "truncated"),
            (b"\x80\x02", "truncated"),
            (b"\x80\x02.", "STOP: stack underflow"),
            (b"\x80\x02X\xff\xff\xff\xff", "needs 4294967295 bytes"),
            (b"\x80\x02h\x03.", "memo entry 3"),
            (b"\x80\x02K\x01K\x02K\x03s.", "not a dict"),
            (b"\x80\x02K\x01K\x02s.", "underflow"),
            (b"\x80\x02t.", "no MARK"),
            (b"\x80\x02I1\n.", "opcode 0x49"),
            (b"\x80\x09.", "protocol 9"),
        ] {
            let err = run(bytes).unwrap_err().to_string();
            assert!(err.contains(needle), "{bytes:?}: {err}");
        }
    }
}
