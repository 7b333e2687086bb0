//! Reading `torch.save` checkpoints of a `state_dict`, in both formats torch writes:
//!
//! - **zip** (torch ≥ 1.6): `<top>/data.pkl` is the pickle, each storage is the record `<top>/data/<key>`,
//!   and `<top>/byteorder` says `little` or `big` (little when absent). The persistent ids are
//!   `('storage', storage_type, key, location, numel)`.
//! - **legacy** (torch < 1.6, or `_use_new_zipfile_serialization=False`): five consecutive pickles — the magic
//!   number, the protocol version (1001), sys_info, the object itself, the list of storage keys — followed, for
//!   each key of that list, by an 8-byte little-endian element count and the storage's little-endian bytes. The
//!   persistent ids are `('storage', storage_type, root_key, location, numel, view_metadata)`, where
//!   `view_metadata` is `None` or `(view_key, offset, numel)` for a storage that is a slice of another.
//!
//! This mirrors `torch/serialization.py` (`_load` and `_legacy_load`). Nothing here trusts a size from the file:
//! record lengths and element counts are checked against the bytes actually present, and the bytes produced
//! (storages read plus tensors made contiguous) may not exceed [`EXPANSION_LIMIT`](crate::pth::EXPANSION_LIMIT) times the file's size.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::pickle::{self, Arena, Id, Pickle, StorageRef, TensorRef, Value};
use crate::{Dtype, Error, TensorData};

/// The first pickle of a legacy checkpoint.
const LEGACY_MAGIC: u128 = 0x1950A86A20F9469CFC6C;
/// The second pickle of a legacy checkpoint.
const LEGACY_PROTOCOL_VERSION: i64 = 1001;
/// Output may exceed the input (a storage shared by two tensors is copied into each, an expanded tensor
/// repeats its elements), but by at most this factor plus 1 MiB, so that a hostile file
/// cannot make the reader allocate without bound.
pub const EXPANSION_LIMIT: u64 = 8;
/// Bytes of output always allowed on top of [`EXPANSION_LIMIT`] × the file size.
const EXPANSION_SLACK: u64 = 1 << 20;
/// Nested dicts deeper than this are not a state_dict (and a dict containing itself would never end).
const MAX_NESTING: usize = 16;
/// Largest `data.pkl` accepted; a state_dict of 100 000 tensors pickles to a few MB.
const MAX_PICKLE_BYTES: u64 = 256 << 20;

/// Which `torch.save` format a checkpoint uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PthFormat {
    /// The zip-based format of torch ≥ 1.6.
    Zip,
    /// The pre-1.6 sequence of pickles followed by raw storages.
    Legacy,
}

/// Reads every tensor of a `state_dict` checkpoint, keys in the order the file stores them.
///
/// Nested dicts are flattened with `.` (`{"model": {"fc.weight": t}}` gives `model.fc.weight`); any value that
/// is neither a tensor nor a dict is an error naming its key.
pub fn read_pth(path: &Path) -> Result<Vec<TensorData>, Error> {
    read_pth_with_format(path).map(|(t, _)| t)
}

/// [`read_pth`], also saying which format the file was in.
pub fn read_pth_with_format(path: &Path) -> Result<(Vec<TensorData>, PthFormat), Error> {
    let mut file = Error::open_regular(path)?;
    let len = file
        .metadata()
        .map_err(|e| Error::io(path, "reading metadata of", e))?
        .len();
    let mut head = [0u8; 4];
    let n = read_up_to(&mut file, &mut head).map_err(|e| Error::io(path, "reading", e))?;
    match detect(path, &head[..n])? {
        // The zip reader seeks to each record; only the legacy format is read whole.
        PthFormat::Zip => read_zip(path, file, Budget::new(path, len)).map(|t| (t, PthFormat::Zip)),
        PthFormat::Legacy => {
            let data = std::fs::read(path).map_err(|e| Error::io(path, "reading", e))?;
            read_legacy(path, &data, Budget::new(path, len)).map(|t| (t, PthFormat::Legacy))
        }
    }
}

/// [`read_pth_with_format`] on a checkpoint already in memory; `path` only names it in errors. This is the entry
/// point for fuzzing.
pub fn read_pth_bytes(path: &Path, bytes: &[u8]) -> Result<(Vec<TensorData>, PthFormat), Error> {
    let budget = Budget::new(path, bytes.len() as u64);
    match detect(path, bytes)? {
        PthFormat::Zip => {
            read_zip(path, std::io::Cursor::new(bytes), budget).map(|t| (t, PthFormat::Zip))
        }
        PthFormat::Legacy => read_legacy(path, bytes, budget).map(|t| (t, PthFormat::Legacy)),
    }
}

fn detect(path: &Path, head: &[u8]) -> Result<PthFormat, Error> {
    match head {
        [] => Err(Error::Format { path: path.into(), reason: "empty file".into() }),
        [b'P', b'K', 3, 4, ..] => Ok(PthFormat::Zip),
        [0x80, ..] => Ok(PthFormat::Legacy),
        other => Err(Error::Format {
            path: path.into(),
            reason: format!(
                "not a torch checkpoint: starts with {:02x?}, expected a zip archive (PK\\x03\\x04) \
                 or a pickle (0x80)",
                &other[..other.len().min(4)]
            ),
        }),
    }
}

/// True if the first bytes look like a `.pth` (zip or pickle) rather than a safetensors file.
pub fn looks_like_pth(head: &[u8]) -> bool {
    head.starts_with(b"PK\x03\x04") || head.first() == Some(&0x80)
}

pub(crate) fn read_up_to(file: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match file.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

/// Bytes the reader may still produce.
struct Budget {
    path: PathBuf,
    left: u64,
}

impl Budget {
    fn new(path: &Path, file_len: u64) -> Self {
        let left = file_len
            .saturating_mul(EXPANSION_LIMIT)
            .saturating_add(EXPANSION_SLACK);
        Budget {
            path: path.into(),
            left,
        }
    }

    fn spend(&mut self, bytes: u64, what: impl FnOnce() -> String) -> Result<(), Error> {
        if bytes > self.left {
            return Err(Error::Storage {
                path: self.path.clone(),
                storage: what(),
                reason: format!(
                    "needs {bytes} more bytes but only {} are allowed for this file \
                     ({EXPANSION_LIMIT} × its size + 1 MiB)",
                    self.left
                ),
            });
        }
        self.left -= bytes;
        Ok(())
    }
}

/// The storage records the pickle referenced: key → (dtype, element count).
#[derive(Default)]
struct Storages {
    records: HashMap<String, (Dtype, u64)>,
}

impl Storages {
    fn note(&mut self, key: &str, dtype: Dtype, numel: u64) -> Result<(), String> {
        match self.records.get(key) {
            None => {
                self.records.insert(key.to_owned(), (dtype, numel));
                Ok(())
            }
            Some(&(d, n)) if d == dtype && n == numel => Ok(()),
            Some(&(d, n)) => Err(format!(
                "storage {key:?} is referenced both as {n} × {d} and as {numel} × {dtype}"
            )),
        }
    }
}

fn storage_dtype(arena: &Arena<'_>, id: Id) -> Result<Dtype, String> {
    match arena.get(id) {
        Value::Global(pickle::Global::StorageType(d)) => Ok(*d),
        other => Err(format!(
            "storage type is a {}, not a torch storage class",
            other.kind()
        )),
    }
}

fn count(arena: &Arena<'_>, id: Id, what: &str) -> Result<u64, String> {
    match arena.int(id) {
        Some(n) if n >= 0 => Ok(n as u64),
        Some(n) => Err(format!("negative {what} {n}")),
        None => Err(format!("{what} is a {}, not an int", arena.get(id).kind())),
    }
}

/// `('storage', storage_type, key, location, numel)` (zip) or
/// `('storage', storage_type, root_key, location, numel, view_metadata)` (legacy).
fn load_persistent_id(
    arena: &Arena<'_>,
    pid: Id,
    storages: &mut Storages,
) -> Result<StorageRef, String> {
    let Some(items) = arena.tuple(pid) else {
        return Err(format!("a {}, expected a tuple", arena.get(pid).kind()));
    };
    match items.first().and_then(|&t| arena.str(t)) {
        Some("storage") => {}
        Some("module") => {
            return Err(
                "the file pickles a whole nn.Module, not a state_dict; save model.state_dict()"
                    .into(),
            )
        }
        _ => return Err("first element is not the string 'storage'".into()),
    }
    if !(items.len() == 5 || items.len() == 6) {
        return Err(format!("{} elements, expected 5 or 6", items.len()));
    }
    let dtype = storage_dtype(arena, items[1])?;
    let Some(key) = arena.str(items[2]) else {
        return Err("storage key is not a string".into());
    };
    let numel = count(arena, items[4], "storage element count")?;
    storages.note(key, dtype, numel)?;
    let root = StorageRef {
        key: key.to_owned(),
        dtype,
        offset: 0,
        numel,
    };
    match items.get(5).map(|&v| (v, arena.get(v))) {
        None | Some((_, Value::None)) => Ok(root),
        Some((view, _)) => {
            let Some(&[_view_key, offset, view_numel]) = arena.tuple(view) else {
                return Err("view metadata is not a (key, offset, size) tuple".into());
            };
            let offset = count(arena, offset, "view offset")?;
            let view_numel = count(arena, view_numel, "view size")?;
            if offset.checked_add(view_numel).is_none_or(|end| end > numel) {
                return Err(format!(
                    "view of {view_numel} elements at offset {offset} lies outside storage {key:?} of {numel}"
                ));
            }
            Ok(StorageRef {
                offset,
                numel: view_numel,
                ..root
            })
        }
    }
}

fn read_zip<R: Read + std::io::Seek>(
    path: &Path,
    file: R,
    mut budget: Budget,
) -> Result<Vec<TensorData>, Error> {
    let zip_err = |source| Error::Zip {
        path: path.into(),
        source,
    };
    let mut archive = zip::ZipArchive::new(file).map_err(zip_err)?;
    // The top folder is named after the file torch saved to; there is one.
    let Some(top) = archive
        .file_names_raw()
        .filter_map(|n| n.strip_suffix(b"/data.pkl"))
        .filter_map(|top| std::str::from_utf8(top).ok())
        .find(|top| !top.contains('/'))
        .map(str::to_owned)
    else {
        return Err(Error::Format {
            path: path.into(),
            reason: "zip archive without a <folder>/data.pkl entry: not a torch checkpoint".into(),
        });
    };

    let big_endian = match archive.by_name(&format!("{top}/byteorder")) {
        Ok(entry) => {
            let mut order = Vec::new();
            entry
                .take(16)
                .read_to_end(&mut order)
                .map_err(|e| Error::io(path, "reading byteorder of", e))?;
            match &order[..] {
                b"little" => false,
                b"big" => true,
                other => {
                    return Err(Error::Format {
                        path: path.into(),
                        reason: format!(
                            "byteorder record is {:?}, not little or big",
                            String::from_utf8_lossy(other)
                        ),
                    })
                }
            }
        }
        Err(zip::result::ZipError::FileNotFound) => false,
        Err(e) => return Err(zip_err(e)),
    };

    let pkl_name = format!("{top}/data.pkl");
    let pkl = {
        let entry = archive.by_name(&pkl_name).map_err(zip_err)?;
        if entry.size() > MAX_PICKLE_BYTES {
            return Err(Error::Format {
                path: path.into(),
                reason: format!(
                    "{pkl_name} is {} bytes, more than the {MAX_PICKLE_BYTES} accepted",
                    entry.size()
                ),
            });
        }
        budget.spend(entry.size(), || pkl_name.clone())?;
        let mut pkl = Vec::new();
        entry
            .take(MAX_PICKLE_BYTES)
            .read_to_end(&mut pkl)
            .map_err(|e| Error::io(path, "reading data.pkl of", e))?;
        pkl
    };

    let mut storages = Storages::default();
    let pickle = pickle::unpickle(path, &pkl, 0, 0, &mut |arena: &Arena<'_>, pid| {
        load_persistent_id(arena, pid, &mut storages)
    })?;
    let tensors = state_dict_entries(path, &pickle, &mut budget)?;

    // Storage records in the order tensors first use them, each read once.
    let mut data: HashMap<String, Vec<u8>> = HashMap::new();
    for (_, t) in &tensors {
        let key = &t.storage.key;
        if data.contains_key(key) {
            continue;
        }
        let (dtype, numel) = storages.records[key];
        let nbytes =
            byte_len(numel, dtype).ok_or_else(|| storage_err(path, key, "byte size overflows"))?;
        let name = format!("{top}/data/{key}");
        let entry = match archive.by_name(&name) {
            Ok(e) => e,
            Err(zip::result::ZipError::FileNotFound) => {
                return Err(storage_err(path, key, format!("record {name} is missing")))
            }
            Err(e) => return Err(zip_err(e)),
        };
        if entry.size() != nbytes {
            return Err(storage_err(
                path,
                key,
                format!(
                    "record {name} holds {} bytes, the pickle says {numel} × {dtype} = {nbytes}",
                    entry.size()
                ),
            ));
        }
        budget.spend(nbytes, || key.clone())?;
        // Grows with the bytes actually decompressed, never preallocated from the declared size.
        let mut bytes = Vec::new();
        entry
            .take(nbytes)
            .read_to_end(&mut bytes)
            .map_err(|e| Error::io(path, "reading a storage of", e))?;
        if bytes.len() as u64 != nbytes {
            return Err(storage_err(
                path,
                key,
                format!("record {name} ends after {} of {nbytes} bytes", bytes.len()),
            ));
        }
        if big_endian {
            for element in bytes.chunks_exact_mut(dtype.size()) {
                element.reverse();
            }
        }
        data.insert(key.clone(), bytes);
    }
    tensors
        .into_iter()
        .map(|(name, t)| {
            let storage = &data[&t.storage.key];
            contiguous(path, name, t, storage, &mut budget)
        })
        .collect()
}

fn read_legacy(path: &Path, data: &[u8], mut budget: Budget) -> Result<Vec<TensorData>, Error> {
    let no_storages =
        &mut |_: &Arena<'_>, _| Err::<StorageRef, _>("not expected in this pickle".to_string());
    let not_torch = |reason: String| Error::Format {
        path: path.into(),
        reason,
    };

    let magic = pickle::unpickle(path, data, 0, 0, no_storages)?;
    let magic_ok = match magic.get(magic.root) {
        Value::BigInt(b) => {
            b.len() <= 16 && {
                let mut full = [0u8; 16];
                full[..b.len()].copy_from_slice(b);
                u128::from_le_bytes(full) == LEGACY_MAGIC
            }
        }
        _ => false,
    };
    if !magic_ok {
        return Err(not_torch(format!(
            "a pickle that does not start with torch's magic number (found a {}): not a legacy torch checkpoint",
            magic.get(magic.root).kind()
        )));
    }
    let version = pickle::unpickle(path, data, magic.end, 0, no_storages)?;
    if version.get(version.root) != &Value::Int(LEGACY_PROTOCOL_VERSION) {
        return Err(not_torch(format!(
            "legacy torch checkpoint of protocol version {:?}, only {LEGACY_PROTOCOL_VERSION} is known",
            version.get(version.root)
        )));
    }
    // sys_info: the byte order it records does not matter, torch always writes storages little-endian.
    let sys_info = pickle::unpickle(path, data, version.end, 0, no_storages)?;

    let mut storages = Storages::default();
    let main = pickle::unpickle(
        path,
        data,
        sys_info.end,
        0,
        &mut |arena: &Arena<'_>, pid| load_persistent_id(arena, pid, &mut storages),
    )?;
    let tensors = state_dict_entries(path, &main, &mut budget)?;

    let keys = pickle::unpickle(path, data, main.end, 0, no_storages)?;
    let Value::List(key_ids) = keys.get(keys.root) else {
        return Err(not_torch(format!(
            "storage key list is a {}, not a list",
            keys.get(keys.root).kind()
        )));
    };
    let mut pos = keys.end;
    let mut slices: HashMap<String, &[u8]> = HashMap::new();
    for &id in key_ids {
        let key = match keys.get(id) {
            Value::Str(s) => s.clone(),
            Value::Bytes(b) => String::from_utf8_lossy(b).into_owned(),
            other => {
                return Err(not_torch(format!(
                    "storage key list holds a {}",
                    other.kind()
                )))
            }
        };
        let Some(&(dtype, numel)) = storages.records.get(&key) else {
            return Err(storage_err(
                path,
                &key,
                "listed among the storages but used by no tensor",
            ));
        };
        let Some(count) = data.get(pos..pos + 8) else {
            return Err(storage_err(
                path,
                &key,
                format!("file ends at byte {} before its element count", data.len()),
            ));
        };
        let count = u64::from_le_bytes(count.try_into().expect("8 bytes"));
        if count != numel {
            return Err(storage_err(
                path,
                &key,
                format!("element count {count} at byte {pos} differs from the {numel} the pickle declares"),
            ));
        }
        let start = pos + 8;
        let left = (data.len() - start) as u64;
        match byte_len(count, dtype) {
            Some(n) if n <= left => {
                slices.insert(key, &data[start..start + n as usize]);
                pos = start + n as usize;
            }
            _ => {
                return Err(storage_err(
                    path,
                    &key,
                    format!(
                    "{count} × {dtype} at byte {start} but only {left} bytes remain in the file"
                ),
                ))
            }
        }
    }
    tensors
        .into_iter()
        .map(|(name, t)| {
            let Some(storage) = slices.get(&t.storage.key) else {
                return Err(storage_err(
                    path,
                    &t.storage.key,
                    format!("tensor {name:?} uses it but it has no data"),
                ));
            };
            contiguous(path, name, t, storage, &mut budget)
        })
        .collect()
}

fn storage_err(path: &Path, key: &str, reason: impl Into<String>) -> Error {
    Error::Storage {
        path: path.into(),
        storage: key.into(),
        reason: reason.into(),
    }
}

fn byte_len(numel: u64, dtype: Dtype) -> Option<u64> {
    numel.checked_mul(dtype.size() as u64)
}

/// The (flattened key, tensor) pairs of the unpickled object, in pickle order.
///
/// Each tensor's name and shape count against `budget` like its bytes: a pickle can store one memoized tensor of
/// high rank under thousands of keys, or under keys nested below a long prefix, for a few bytes per entry.
fn state_dict_entries<'p>(
    path: &Path,
    pickle: &'p Pickle,
    budget: &mut Budget,
) -> Result<Vec<(String, &'p TensorRef)>, Error> {
    let mut out = Vec::new();
    flatten(path, pickle, pickle.root, "", 0, budget, &mut out)?;
    let mut seen = std::collections::HashSet::new();
    if let Some((name, _)) = out.iter().find(|(name, _)| !seen.insert(name.as_str())) {
        return Err(Error::Structure {
            path: path.into(),
            key: name.clone(),
            reason: "appears twice".into(),
        });
    }
    Ok(out)
}

fn flatten<'p>(
    path: &Path,
    pickle: &'p Pickle,
    id: Id,
    prefix: &str,
    depth: usize,
    budget: &mut Budget,
    out: &mut Vec<(String, &'p TensorRef)>,
) -> Result<(), Error> {
    let structure = |key: &str, reason: String| Error::Structure {
        path: path.into(),
        key: key.into(),
        reason,
    };
    let Value::Dict(entries) = pickle.get(id) else {
        return Err(structure(
            prefix,
            format!(
                "a {}, expected a dict of tensors (a state_dict)",
                pickle.get(id).kind()
            ),
        ));
    };
    if depth >= MAX_NESTING {
        return Err(structure(
            prefix,
            format!("dicts nested more than {MAX_NESTING} deep"),
        ));
    }
    for &(k, v) in entries {
        let key = match pickle.get(k) {
            Value::Str(s) => s.as_str(),
            // Python 2 wrote `str` keys as bytes.
            Value::Bytes(b) if std::str::from_utf8(b).is_ok() => {
                std::str::from_utf8(b).expect("checked")
            }
            other => {
                return Err(structure(
                    prefix,
                    format!("a key is a {}, not a string", other.kind()),
                ))
            }
        };
        let name = if prefix.is_empty() {
            key.to_owned()
        } else {
            format!("{prefix}.{key}")
        };
        match pickle.get(v) {
            Value::Tensor(t) => {
                let meta = name.len() + std::mem::size_of::<usize>() * t.size.len();
                budget.spend(meta as u64, || {
                    format!("{} (name and shape of tensor {name:?})", t.storage.key)
                })?;
                out.push((name, &**t));
            }
            Value::Dict(_) => flatten(path, pickle, v, &name, depth + 1, budget, out)?,
            other => {
                return Err(structure(
                    &name,
                    format!(
                        "a {}, not a tensor (only state_dicts are converted)",
                        other.kind()
                    ),
                ))
            }
        }
    }
    Ok(())
}

/// Copies the elements a strided view addresses into a contiguous row-major buffer.
fn contiguous(
    path: &Path,
    name: String,
    t: &TensorRef,
    storage: &[u8],
    budget: &mut Budget,
) -> Result<TensorData, Error> {
    let bad = |reason: String| Error::Structure {
        path: path.into(),
        key: name.clone(),
        reason,
    };
    let dtype = t.storage.dtype;
    let es = dtype.size();
    let numel = t.size.iter().try_fold(1u64, |acc, &d| acc.checked_mul(d));
    let Some(numel) = numel else {
        return Err(bad(format!("size {:?} overflows", t.size)));
    };
    let nbytes =
        byte_len(numel, dtype).ok_or_else(|| bad(format!("size {:?} overflows", t.size)))?;
    let shape: Vec<usize> = t
        .size
        .iter()
        .map(|&d| usize::try_from(d))
        .collect::<Result<_, _>>()
        .map_err(|_| bad(format!("size {:?} too large", t.size)))?;
    if numel > 0 {
        // Largest element index addressed, relative to the storage window.
        let last = t
            .size
            .iter()
            .zip(&t.stride)
            .try_fold(t.offset, |acc, (&d, &s)| {
                (d - 1).checked_mul(s).and_then(|x| x.checked_add(acc))
            });
        if last.is_none_or(|last| last >= t.storage.numel) {
            return Err(bad(format!(
                "offset {} size {:?} stride {:?} reaches past the {} elements of storage {:?}",
                t.offset, t.size, t.stride, t.storage.numel, t.storage.key
            )));
        }
    }
    budget.spend(nbytes, || format!("{} (tensor {name:?})", t.storage.key))?;
    // The storage window in bytes; its bounds were checked when the storage was read or the view was declared.
    let window_start = (t.storage.offset as usize) * es;
    let window = &storage[window_start..window_start + t.storage.numel as usize * es];

    let mut data = Vec::with_capacity(nbytes as usize);
    if numel > 0 {
        let rank = shape.len();
        // Row-major strides of a contiguous tensor of this shape; dims of size 1 may have any stride.
        let is_contiguous = {
            let mut expect = 1u64;
            let mut ok = true;
            for i in (0..rank).rev() {
                if t.size[i] != 1 && t.stride[i] != expect {
                    ok = false;
                }
                expect *= t.size[i];
            }
            ok
        };
        if is_contiguous {
            let start = t.offset as usize * es;
            data.extend_from_slice(&window[start..start + nbytes as usize]);
        } else {
            // Odometer over all but the innermost dimension; the innermost is copied element by element (or as
            // one run when its stride is 1).
            let inner = if rank == 0 { 1 } else { shape[rank - 1] };
            let inner_stride = if rank == 0 {
                1
            } else {
                t.stride[rank - 1] as usize
            };
            let mut index = vec![0usize; rank.saturating_sub(1)];
            loop {
                let base = t.offset as usize
                    + index
                        .iter()
                        .zip(&t.stride)
                        .map(|(&i, &s)| i * s as usize)
                        .sum::<usize>();
                if inner_stride == 1 {
                    data.extend_from_slice(&window[base * es..(base + inner) * es]);
                } else {
                    for j in 0..inner {
                        let e = base + j * inner_stride;
                        data.extend_from_slice(&window[e * es..(e + 1) * es]);
                    }
                }
                // Advance the odometer; done when it wraps.
                let mut d = index.len();
                loop {
                    if d == 0 {
                        return Ok(TensorData {
                            name,
                            dtype,
                            shape,
                            data,
                        });
                    }
                    d -= 1;
                    index[d] += 1;
                    if index[d] < shape[d] {
                        break;
                    }
                    index[d] = 0;
                }
            }
        }
    }
    Ok(TensorData {
        name,
        dtype,
        shape,
        data,
    })
}
