//! PyTorch's `torch.save` format for a state dict, read from untrusted bytes and written.
//!
//! A `.pth` file is a zip: `<dir>/data.pkl` is a pickle of the state dict whose tensors point to
//! raw little-endian storages `<dir>/data/<key>`. A pickle is a program for a stack machine that
//! may name any Python callable, so it is never run as such: [`scan`] walks the opcodes first and
//! refuses any opcode or GLOBAL outside the handful `torch.save` emits for a state dict, and any
//! stream whose objects would grow past fixed caps (a memo can copy an object many times, and
//! nesting could recurse deeply). Only then is it parsed, by candle's pickle reader, into plain
//! data — candle never imports or calls anything, it records names — and the tensors are read
//! from the storages with every offset, shape and stride checked against the bytes at hand.

use std::collections::HashMap;
use std::io::Cursor;

use candle_core::pickle::{Object, Stack};

use super::Sb3Error;
use super::archive::Archive;

/// The only GLOBALs a state dict of tensors names (what `torch.load(weights_only=True)` allows
/// for one). Anything else — `builtins.eval`, `os.system`, a custom class — is refused.
const ALLOWED_GLOBALS: &[(&str, &str)] = &[
    ("collections", "OrderedDict"),
    ("torch._utils", "_rebuild_tensor_v2"),
    ("torch._utils", "_rebuild_parameter"),
    ("torch", "FloatStorage"),
    ("torch", "DoubleStorage"),
    ("torch", "HalfStorage"),
    ("torch", "BFloat16Storage"),
    ("torch", "LongStorage"),
    ("torch", "IntStorage"),
    ("torch", "ByteStorage"),
    ("torch", "BoolStorage"),
];

/// Caps on the objects a pickle may build (a real SB3 policy has a few hundred nodes).
const MAX_PICKLE_BYTES: usize = 4 << 20;
const MAX_NODES: u64 = 1_000_000;
/// Nodes copied by memo puts and gets, summed over the stream.
const MAX_WORK: u64 = 4_000_000;
const MAX_DEPTH: u32 = 32;
const MAX_STACK: usize = 100_000;
/// Most elements of one tensor.
const MAX_ELEMENTS: usize = 16 << 20;

/// One value on the scanner's stack: how many nodes it holds and how deeply they nest.
#[derive(Clone, Copy)]
enum Slot {
    Mark,
    Value { nodes: u64, depth: u32 },
}

struct Scanner<'a> {
    bytes: &'a [u8],
    pos: usize,
    stack: Vec<Slot>,
    memo: HashMap<u32, (u64, u32)>,
    work: u64,
}

fn refuse(reason: String) -> Sb3Error {
    Sb3Error::Pickle(reason)
}

impl<'a> Scanner<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], Sb3Error> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or_else(|| refuse(format!("truncated {what} at byte {}", self.pos)))?;
        let out = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn u32(&mut self, what: &str) -> Result<u32, Sb3Error> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn line(&mut self) -> Result<&'a str, Sb3Error> {
        let rest = &self.bytes[self.pos..];
        let len = rest.iter().take(256).position(|&b| b == b'\n');
        let len = len.ok_or_else(|| refuse(format!("GLOBAL at byte {} has no name line of at most 256 bytes", self.pos)))?;
        let line = self.take(len + 1, "GLOBAL")?;
        std::str::from_utf8(&line[..len]).map_err(|_| refuse("a GLOBAL name is not UTF-8".into()))
    }

    fn push(&mut self, nodes: u64, depth: u32) -> Result<(), Sb3Error> {
        if nodes > MAX_NODES {
            return Err(refuse(format!("the pickle builds an object of more than {MAX_NODES} parts")));
        }
        if depth > MAX_DEPTH {
            return Err(refuse(format!("the pickle nests objects more than {MAX_DEPTH} deep")));
        }
        if self.stack.len() >= MAX_STACK {
            return Err(refuse(format!("the pickle's stack grows past {MAX_STACK} entries")));
        }
        self.stack.push(Slot::Value { nodes, depth });
        Ok(())
    }

    fn pop(&mut self) -> Result<(u64, u32), Sb3Error> {
        match self.stack.pop() {
            Some(Slot::Value { nodes, depth }) => Ok((nodes, depth)),
            Some(Slot::Mark) => Err(refuse(format!("a MARK where a value was expected at byte {}", self.pos))),
            None => Err(refuse(format!("stack underflow at byte {}", self.pos))),
        }
    }

    /// Pops `n` values and pushes the container holding them.
    fn combine(&mut self, n: usize) -> Result<(), Sb3Error> {
        let (mut nodes, mut depth) = (1u64, 0u32);
        for _ in 0..n {
            let (k, d) = self.pop()?;
            nodes += k;
            depth = depth.max(d);
        }
        self.push(nodes, depth + 1)
    }

    /// Pops up to the last MARK; returns what the popped values add up to.
    fn pop_to_mark(&mut self) -> Result<(u64, u32), Sb3Error> {
        let (mut nodes, mut depth) = (0u64, 0u32);
        loop {
            match self.stack.pop() {
                Some(Slot::Mark) => return Ok((nodes, depth)),
                Some(Slot::Value { nodes: k, depth: d }) => {
                    nodes += k;
                    depth = depth.max(d);
                }
                None => return Err(refuse(format!("no MARK to pop to at byte {}", self.pos))),
            }
        }
    }

    /// Adds values into the container on top of the stack (APPEND, SETITEM and their batches).
    fn grow_top(&mut self, nodes: u64, depth: u32) -> Result<(), Sb3Error> {
        let (k, d) = self.pop()?;
        self.push(k + nodes, d.max(depth + 1))
    }

    fn copy_cost(&mut self, nodes: u64) -> Result<(), Sb3Error> {
        self.work += nodes;
        if self.work > MAX_WORK {
            return Err(refuse(format!("the pickle copies more than {MAX_WORK} object parts through its memo")));
        }
        Ok(())
    }

    fn put(&mut self, id: u32) -> Result<(), Sb3Error> {
        let top = match self.stack.last() {
            Some(Slot::Value { nodes, depth }) => (*nodes, *depth),
            _ => return Err(refuse(format!("a memo PUT with no value on the stack at byte {}", self.pos))),
        };
        self.copy_cost(top.0)?;
        if self.memo.len() >= MAX_STACK && !self.memo.contains_key(&id) {
            return Err(refuse(format!("the pickle's memo grows past {MAX_STACK} entries")));
        }
        self.memo.insert(id, top);
        Ok(())
    }

    fn get(&mut self, id: u32) -> Result<(), Sb3Error> {
        let (nodes, depth) = *self.memo.get(&id).ok_or_else(|| refuse(format!("memo GET of unknown id {id}")))?;
        self.copy_cost(nodes)?;
        self.push(nodes, depth)
    }

    fn run(&mut self) -> Result<(), Sb3Error> {
        loop {
            let at = self.pos;
            let op = self.take(1, "opcode")?[0];
            match op {
                0x80 => {
                    let version = self.take(1, "PROTO")?[0];
                    if !(2..=5).contains(&version) {
                        return Err(refuse(format!("pickle protocol {version} (PyTorch writes 2)")));
                    }
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    if !ALLOWED_GLOBALS.contains(&(module, name)) {
                        return Err(refuse(format!(
                            "it names `{module}.{name}`, which PyTorch's tensor format does not use; nothing was run or imported"
                        )));
                    }
                    self.push(1, 0)?;
                }
                b'q' => {
                    let id = self.take(1, "BINPUT")?[0] as u32;
                    self.put(id)?;
                }
                b'r' => {
                    let id = self.u32("LONG_BINPUT")?;
                    self.put(id)?;
                }
                b'h' => {
                    let id = self.take(1, "BINGET")?[0] as u32;
                    self.get(id)?;
                }
                b'j' => {
                    let id = self.u32("LONG_BINGET")?;
                    self.get(id)?;
                }
                b')' | b']' | b'}' | b'N' | 0x88 | 0x89 => self.push(1, 0)?,
                // BININT1, BININT2, BININT, BINFLOAT: a fixed-size argument.
                b'K' | b'M' | b'J' | b'G' => {
                    let size = match op {
                        b'K' => 1,
                        b'M' => 2,
                        b'J' => 4,
                        _ => 8,
                    };
                    self.take(size, "number")?;
                    self.push(1, 0)?;
                }
                0x8a => {
                    // candle shifts by 8 * byte index: more than 8 bytes would overflow.
                    let n = self.take(1, "LONG1")?[0] as usize;
                    if n > 8 {
                        return Err(refuse(format!("a LONG1 of {n} bytes at byte {at}")));
                    }
                    self.take(n, "LONG1")?;
                    self.push(1, 0)?;
                }
                b'X' => {
                    let len = self.u32("BINUNICODE")? as usize;
                    // Checked here because the parser allocates the declared length first.
                    if len > 1 << 16 {
                        return Err(refuse(format!("a string of {len} bytes at byte {at}")));
                    }
                    self.take(len, "BINUNICODE")?;
                    self.push(1, 0)?;
                }
                b'(' => {
                    if self.stack.len() >= MAX_STACK {
                        return Err(refuse(format!("the pickle's stack grows past {MAX_STACK} entries")));
                    }
                    self.stack.push(Slot::Mark);
                }
                b't' => {
                    let (nodes, depth) = self.pop_to_mark()?;
                    self.push(nodes + 1, depth + 1)?;
                }
                0x85 => self.combine(1)?,
                0x86 => self.combine(2)?,
                0x87 => self.combine(3)?,
                b'R' | 0x81 | b'b' => self.combine(2)?,
                b'Q' => self.combine(1)?,
                b'a' => {
                    let (nodes, depth) = self.pop()?;
                    self.grow_top(nodes, depth)?;
                }
                b's' => {
                    let (n1, d1) = self.pop()?;
                    let (n2, d2) = self.pop()?;
                    self.grow_top(n1 + n2, d1.max(d2))?;
                }
                b'e' | b'u' => {
                    let (nodes, depth) = self.pop_to_mark()?;
                    self.grow_top(nodes, depth)?;
                }
                b'.' => return Ok(()),
                other => {
                    return Err(refuse(format!(
                        "opcode {other:#04x} at byte {at} is not one PyTorch's tensor format uses"
                    )));
                }
            }
        }
    }
}

/// Checks that `pickle` only uses the opcodes and GLOBALs of a PyTorch state dict and stays within
/// the caps; nothing is built.
pub fn scan(pickle: &[u8]) -> Result<(), Sb3Error> {
    if pickle.len() > MAX_PICKLE_BYTES {
        return Err(refuse(format!("{} bytes; at most {MAX_PICKLE_BYTES} are read", pickle.len())));
    }
    Scanner { bytes: pickle, pos: 0, stack: Vec::new(), memo: HashMap::new(), work: 0 }.run()
}

/// A float32 tensor from a state dict.
#[derive(Clone, Debug, PartialEq)]
pub struct StateTensor {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// Reads a `torch.save`d state dict of float32 tensors, in the file's order.
pub fn read_state_dict(pth: &[u8]) -> Result<Vec<(String, StateTensor)>, Sb3Error> {
    let mut zip = Archive::open(pth, "policy.pth")?;
    let pkl = zip
        .names()
        .iter()
        .find(|n| n.ends_with("data.pkl"))
        .cloned()
        .ok_or_else(|| Sb3Error::Missing(format!("policy.pth has no `data.pkl`; found: {}", zip.names().join(", "))))?;
    let dir = pkl.strip_suffix("data.pkl").unwrap_or_default().to_string();
    if let Some(order) = zip.read(&format!("{dir}byteorder"))?
        && order != b"little"
    {
        return Err(Sb3Error::Unsupported(format!(
            "policy.pth stores its tensors `{}`-endian; only little-endian is read",
            String::from_utf8_lossy(&order)
        )));
    }
    let pickle = zip.require(&pkl, "the state dict")?;
    scan(&pickle)?;
    let mut stack = Stack::empty();
    stack.read_loop(&mut Cursor::new(&pickle)).map_err(|e| refuse(e.to_string()))?;
    let root = stack.finalize().map_err(|e| refuse(e.to_string()))?;
    let Object::Dict(entries) = root else {
        return Err(refuse("the pickle holds no state dict (a dict of tensors)".into()));
    };
    let mut out: Vec<(String, StateTensor)> = Vec::new();
    for (key, value) in entries {
        let Object::Unicode(name) = key else {
            return Err(refuse("a state-dict key is not a string".into()));
        };
        // PyTorch keeps each module's version here, as the dict's attribute.
        if name == "_metadata" {
            continue;
        }
        let info = tensor_info(value).map_err(|reason| Sb3Error::Tensor { name: name.clone(), reason })?;
        let tensor = read_tensor(&mut zip, &dir, &info).map_err(|e| match e {
            Sb3Error::Tensor { reason, .. } => Sb3Error::Tensor { name: name.clone(), reason },
            other => other,
        })?;
        if out.iter().any(|(n, _)| *n == name) {
            return Err(Sb3Error::Tensor { name, reason: "appears twice in the state dict".into() });
        }
        out.push((name, tensor));
    }
    Ok(out)
}

struct TensorInfo {
    storage_class: String,
    key: String,
    storage_len: usize,
    offset: usize,
    shape: Vec<usize>,
    stride: Vec<usize>,
}

fn small_int(o: &Object, what: &str) -> Result<usize, String> {
    match o {
        Object::Int(i) if *i >= 0 => Ok(*i as usize),
        Object::Long(i) if *i >= 0 && *i <= u32::MAX as i64 => Ok(*i as usize),
        other => Err(format!("{what} is {}, not a non-negative integer", kind(other))),
    }
}

fn ints(o: &Object, what: &str) -> Result<Vec<usize>, String> {
    match o {
        Object::Tuple(items) if items.len() <= 8 => items.iter().map(|i| small_int(i, what)).collect(),
        other => Err(format!("{what} is {}, not a tuple of at most 8 integers", kind(other))),
    }
}

fn kind(o: &Object) -> &'static str {
    match o {
        Object::Class { .. } => "a class",
        Object::Int(_) | Object::Long(_) => "an integer",
        Object::Float(_) => "a float",
        Object::Unicode(_) => "a string",
        Object::Bool(_) => "a bool",
        Object::None => "None",
        Object::Tuple(_) => "a tuple",
        Object::List(_) => "a list",
        Object::Mark => "a mark",
        Object::Dict(_) => "a dict",
        Object::Reduce { .. } => "a call",
        Object::Build { .. } => "a built object",
        Object::PersistentLoad(_) => "a storage reference",
    }
}

fn is_class(o: &Object, module: &str, name: &str) -> bool {
    matches!(o, Object::Class { module_name, class_name } if module_name == module && class_name == name)
}

/// `_rebuild_tensor_v2((storage, offset, size, stride, ...))`, possibly inside
/// `_rebuild_parameter((tensor, requires_grad, hooks))`.
fn tensor_info(value: Object) -> Result<TensorInfo, String> {
    let Object::Reduce { callable, args } = value else {
        return Err(format!("is {}, not a tensor", kind(&value)));
    };
    let (callable, args) = if is_class(&callable, "torch._utils", "_rebuild_parameter") {
        match *args {
            Object::Tuple(mut items) if !items.is_empty() => match items.swap_remove(0) {
                Object::Reduce { callable, args } => (callable, args),
                other => return Err(format!("is a parameter of {}, not of a tensor", kind(&other))),
            },
            other => return Err(format!("is a parameter built from {}", kind(&other))),
        }
    } else {
        (callable, args)
    };
    if !is_class(&callable, "torch._utils", "_rebuild_tensor_v2") {
        return Err("is not a plain tensor (`torch._utils._rebuild_tensor_v2`)".into());
    }
    let Object::Tuple(args) = *args else {
        return Err("has no argument tuple".into());
    };
    if args.len() < 4 {
        return Err(format!("has {} rebuild arguments, expected at least 4", args.len()));
    }
    let Object::PersistentLoad(storage) = &args[0] else {
        return Err(format!("storage is {}, not a storage reference", kind(&args[0])));
    };
    let Object::Tuple(storage) = storage.as_ref() else {
        return Err("storage reference is not a tuple".into());
    };
    match storage.as_slice() {
        [Object::Unicode(tag), Object::Class { module_name, class_name }, Object::Unicode(key), _location, size]
            if tag == "storage" && module_name == "torch" =>
        {
            Ok(TensorInfo {
                storage_class: class_name.clone(),
                key: key.clone(),
                storage_len: small_int(size, "storage size")?,
                offset: small_int(&args[1], "storage offset")?,
                shape: ints(&args[2], "shape")?,
                stride: ints(&args[3], "stride")?,
            })
        }
        _ => Err("storage reference is not (`storage`, torch.<Type>Storage, key, location, size)".into()),
    }
}

fn read_tensor(zip: &mut Archive, dir: &str, info: &TensorInfo) -> Result<StateTensor, Sb3Error> {
    let bad = |reason: String| Sb3Error::Tensor { name: String::new(), reason };
    if info.storage_class != "FloatStorage" {
        return Err(bad(format!("is stored as {}; SB3 models hold float32 (FloatStorage)", info.storage_class)));
    }
    if info.shape.len() != info.stride.len() {
        return Err(bad(format!("shape {:?} and stride {:?} differ in rank", info.shape, info.stride)));
    }
    let numel = info.shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)).filter(|&n| n <= MAX_ELEMENTS);
    let numel = numel.ok_or_else(|| bad(format!("shape {:?} has more than {MAX_ELEMENTS} elements", info.shape)))?;
    // Row-major strides; a dimension of size 1 may carry any stride.
    let mut expected = 1usize;
    for (&d, &s) in info.shape.iter().zip(&info.stride).rev() {
        if d != 1 && s != expected {
            return Err(bad(format!("is not contiguous (shape {:?}, stride {:?})", info.shape, info.stride)));
        }
        expected *= d;
    }
    if info.offset.checked_add(numel).is_none_or(|end| end > info.storage_len) {
        return Err(bad(format!(
            "offset {} + {numel} elements runs past its storage of {}",
            info.offset, info.storage_len
        )));
    }
    let entry = format!("{dir}data/{}", info.key);
    let bytes = zip.require(&entry, "a tensor's storage")?;
    if (bytes.len() as u64) < info.storage_len as u64 * 4 {
        return Err(bad(format!("storage `{entry}` holds {} bytes, {} declared", bytes.len(), info.storage_len * 4)));
    }
    let start = info.offset * 4;
    let values: Vec<f32> = bytes[start..start + numel * 4]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok(StateTensor { shape: info.shape.clone(), values })
}

// ---------------------------------------------------------------------------------------------
// Writing: the fixed opcode sequence of `torch.save(state_dict)` (protocol 2).

/// Builds a pickle stream from the opcodes `torch.save` emits.
pub struct PickleWriter {
    out: Vec<u8>,
}

impl Default for PickleWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl PickleWriter {
    pub fn new() -> Self {
        Self { out: vec![0x80, 2] }
    }

    pub fn global(&mut self, module: &str, name: &str) -> &mut Self {
        self.out.push(b'c');
        self.out.extend_from_slice(module.as_bytes());
        self.out.push(b'\n');
        self.out.extend_from_slice(name.as_bytes());
        self.out.push(b'\n');
        self
    }

    pub fn string(&mut self, s: &str) -> &mut Self {
        self.out.push(b'X');
        self.out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        self.out.extend_from_slice(s.as_bytes());
        self
    }

    pub fn int(&mut self, v: i64) -> &mut Self {
        match v {
            0..=255 => self.out.extend_from_slice(&[b'K', v as u8]),
            256..=65535 => {
                self.out.push(b'M');
                self.out.extend_from_slice(&(v as u16).to_le_bytes());
            }
            _ if v >= i32::MIN as i64 && v <= i32::MAX as i64 => {
                self.out.push(b'J');
                self.out.extend_from_slice(&(v as i32).to_le_bytes());
            }
            _ => {
                self.out.extend_from_slice(&[0x8a, 8]);
                self.out.extend_from_slice(&v.to_le_bytes());
            }
        }
        self
    }

    pub fn float(&mut self, v: f64) -> &mut Self {
        self.out.push(b'G');
        self.out.extend_from_slice(&v.to_be_bytes());
        self
    }

    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.out.push(if v { 0x88 } else { 0x89 });
        self
    }

    pub fn none(&mut self) -> &mut Self {
        self.out.push(b'N');
        self
    }

    pub fn op(&mut self, op: u8) -> &mut Self {
        self.out.push(op);
        self
    }

    /// `(items...)` from a MARK: callers push the items between `mark()` and `tuple()`.
    pub fn mark(&mut self) -> &mut Self {
        self.op(b'(')
    }

    pub fn tuple(&mut self) -> &mut Self {
        self.op(b't')
    }

    pub fn ints_tuple(&mut self, values: &[usize]) -> &mut Self {
        self.mark();
        for &v in values {
            self.int(v as i64);
        }
        self.tuple()
    }

    /// `collections.OrderedDict()`.
    pub fn ordered_dict(&mut self) -> &mut Self {
        self.global("collections", "OrderedDict").op(b')').op(b'R')
    }

    pub fn finish(mut self) -> Vec<u8> {
        self.out.push(b'.');
        self.out
    }
}

/// `torch.save(OrderedDict(tensors))` as PyTorch lays it out: `archive/data.pkl`, one storage per
/// tensor in `archive/data/<i>`, `archive/byteorder` and `archive/version`.
pub fn write_state_dict(tensors: &[(String, StateTensor)]) -> Result<Vec<u8>, Sb3Error> {
    let mut p = PickleWriter::new();
    p.ordered_dict().mark();
    for (i, (name, t)) in tensors.iter().enumerate() {
        let mut stride = vec![1usize; t.shape.len()];
        for d in (0..t.shape.len().saturating_sub(1)).rev() {
            stride[d] = stride[d + 1] * t.shape[d + 1];
        }
        p.string(name).global("torch._utils", "_rebuild_tensor_v2").mark();
        p.mark().string("storage").global("torch", "FloatStorage").string(&i.to_string()).string("cpu");
        p.int(t.values.len() as i64).tuple().op(b'Q');
        p.int(0).ints_tuple(&t.shape).ints_tuple(&stride).bool(false).ordered_dict().tuple().op(b'R');
    }
    p.op(b'u');
    let storages = tensors.iter().map(|(_, t)| t.values.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    write_pth(p.finish(), storages)
}

/// A `.pth` zip around a pickle and its storages (`archive/data/0`, `1`, ...).
pub fn write_pth(pickle: Vec<u8>, storages: Vec<Vec<u8>>) -> Result<Vec<u8>, Sb3Error> {
    let mut entries = vec![("archive/data.pkl".to_string(), pickle), ("archive/byteorder".into(), b"little".to_vec())];
    entries.extend(storages.into_iter().enumerate().map(|(i, s)| (format!("archive/data/{i}"), s)));
    entries.push(("archive/version".into(), b"3\n".to_vec()));
    super::archive::write_stored(&entries)
}
