//! A restricted pickle reader for PyTorch state_dicts: only the opcodes `torch.save`
//! emits for tensors, containers and plain values (protocols 2 to 4), and only these
//! globals: `collections.OrderedDict`, `torch._utils._rebuild_tensor_v2`,
//! `torch._utils._rebuild_parameter` and `torch.*Storage`. Anything else is an error
//! naming the opcode or the global. Nothing is executed or imported; every length is
//! checked against the bytes left before anything is allocated, and nesting, memo and
//! stack sizes are bounded.

use std::collections::HashMap;

/// What kind of pickle a reader refuses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PickleErrorKind {
    /// It ends before its own lengths say.
    Truncated,
    /// Its opcodes do not build a state_dict (a bad stack, mark, memo or argument).
    Malformed,
    /// An opcode, protocol or global a state_dict does not need: refused, not run.
    Unsupported,
    /// Beyond a bound on nesting, stack, memo or expansion.
    Limit,
}

/// A refused pickle: its kind, and what exactly.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{detail}")]
pub struct PickleError {
    pub kind: PickleErrorKind,
    pub detail: String,
}

impl PickleError {
    fn new(kind: PickleErrorKind, detail: impl Into<String>) -> Self {
        Self { kind, detail: detail.into() }
    }
    fn truncated(d: impl Into<String>) -> Self {
        Self::new(PickleErrorKind::Truncated, d)
    }
    fn malformed(d: impl Into<String>) -> Self {
        Self::new(PickleErrorKind::Malformed, d)
    }
    fn unsupported(d: impl Into<String>) -> Self {
        Self::new(PickleErrorKind::Unsupported, d)
    }
    fn limit(d: impl Into<String>) -> Self {
        Self::new(PickleErrorKind::Limit, d)
    }
}

/// Element types of torch storages this reader knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StorageDtype {
    F32,
    F16,
    BF16,
    F64,
    I64,
    I32,
    I8,
    U8,
    Bool,
}

impl StorageDtype {
    fn from_class(name: &str) -> Option<Self> {
        Some(match name {
            "FloatStorage" => Self::F32,
            "HalfStorage" => Self::F16,
            "BFloat16Storage" => Self::BF16,
            "DoubleStorage" => Self::F64,
            "LongStorage" => Self::I64,
            "IntStorage" => Self::I32,
            "CharStorage" => Self::I8,
            "ByteStorage" => Self::U8,
            "BoolStorage" => Self::Bool,
            _ => return None,
        })
    }
    pub fn size(self) -> usize {
        match self {
            Self::F64 | Self::I64 => 8,
            Self::F32 | Self::I32 => 4,
            Self::F16 | Self::BF16 => 2,
            Self::I8 | Self::U8 | Self::Bool => 1,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Global {
    OrderedDict,
    RebuildTensorV2,
    RebuildParameter,
    Storage(StorageDtype),
}

/// A tensor as pickled: a view into a storage of the archive.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorRef {
    pub dtype: StorageDtype,
    pub key: String,
    pub storage_numel: usize,
    pub offset: usize,
    pub size: Vec<usize>,
    pub stride: Vec<usize>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    Dict(Vec<(Value, Value)>),
    Global(Global),
    Storage { dtype: StorageDtype, key: String, numel: usize },
    StoredTensor(TensorRef),
}

/// Deepest container nesting accepted (a state_dict needs about 5).
pub const MAX_DEPTH: usize = 64;
const MAX_STACK: usize = 1 << 20;
const MAX_MEMO: usize = 1 << 20;
/// The largest pickle read. Every opcode takes at least one byte, so this bounds the
/// opcode count too (a ResNet-18 state_dict's pickle is about 30 KB).
pub const MAX_PICKLE_BYTES: usize = 16 << 20;

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        if self.b.len() - self.pos < n {
            return Err(PickleError::truncated(format!("pickle truncated at byte {} (needs {n} more)", self.pos)));
        }
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, PickleError> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Result<u32, PickleError> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u64(&mut self) -> Result<u64, PickleError> {
        let s = self.take(8)?;
        Ok(u64::from_le_bytes(s.try_into().unwrap()))
    }
    fn line(&mut self) -> Result<&'a str, PickleError> {
        let rest = &self.b[self.pos..];
        let n =
            rest.iter().position(|&c| c == b'\n').ok_or(PickleError::malformed("pickle GLOBAL without a newline"))?;
        let s =
            std::str::from_utf8(&rest[..n]).map_err(|_| PickleError::malformed("pickle GLOBAL name is not UTF-8"))?;
        self.pos += n + 1;
        Ok(s)
    }
    fn str(&mut self, n: usize) -> Result<String, PickleError> {
        std::str::from_utf8(self.take(n)?)
            .map(str::to_string)
            .map_err(|_| PickleError::malformed(format!("pickle string at byte {} is not UTF-8", self.pos)))
    }
}

fn global(module: &str, name: &str) -> Result<Global, PickleError> {
    match (module, name) {
        ("collections", "OrderedDict") => Ok(Global::OrderedDict),
        ("torch._utils", "_rebuild_tensor_v2") => Ok(Global::RebuildTensorV2),
        ("torch._utils", "_rebuild_parameter") => Ok(Global::RebuildParameter),
        ("torch", s) if StorageDtype::from_class(s).is_some() => {
            Ok(Global::Storage(StorageDtype::from_class(s).unwrap()))
        }
        _ => Err(PickleError::unsupported(format!(
            "pickle references global {module}.{name}, which a state_dict does not need (refused)"
        ))),
    }
}

fn usize_of(v: &Value, what: &str) -> Result<usize, PickleError> {
    match v {
        Value::Int(i) if *i >= 0 => Ok(*i as usize),
        _ => Err(PickleError::malformed(format!("{what} is {v:?}, expected a non-negative integer"))),
    }
}

fn usizes(v: &Value, what: &str) -> Result<Vec<usize>, PickleError> {
    match v {
        Value::Tuple(x) | Value::List(x) => x.iter().map(|e| usize_of(e, what)).collect(),
        _ => Err(PickleError::malformed(format!("{what} is {v:?}, expected a tuple of integers"))),
    }
}

/// `func(*args)` for the allowed globals.
fn reduce(f: Global, args: Vec<Value>) -> Result<Value, PickleError> {
    match f {
        Global::OrderedDict if args.is_empty() => Ok(Value::Dict(Vec::new())),
        Global::RebuildTensorV2 if (6..=7).contains(&args.len()) => {
            let Value::Storage { dtype, key, numel } = &args[0] else {
                return Err(PickleError::malformed(format!("_rebuild_tensor_v2 storage argument is {:?}", args[0])));
            };
            let size = usizes(&args[2], "tensor size")?;
            let stride = usizes(&args[3], "tensor stride")?;
            if size.len() != stride.len() || size.len() > 8 {
                return Err(PickleError::malformed(format!("tensor size {size:?} and stride {stride:?} do not match")));
            }
            Ok(Value::StoredTensor(TensorRef {
                dtype: *dtype,
                key: key.clone(),
                storage_numel: *numel,
                offset: usize_of(&args[1], "storage offset")?,
                size,
                stride,
            }))
        }
        Global::RebuildParameter if args.len() == 3 => match &args[0] {
            Value::StoredTensor(_) => Ok(args.into_iter().next().unwrap()),
            other => Err(PickleError::malformed(format!("_rebuild_parameter of {other:?}"))),
        },
        g => Err(PickleError::malformed(format!("{g:?} called with {} arguments", args.len()))),
    }
}

/// The machine's stack, with each value's nesting depth beside it (kept in O(1) as
/// containers fill), so that a pathologically deep pickle is refused while building.
#[derive(Default)]
struct Stack {
    v: Vec<Value>,
    d: Vec<usize>,
    marks: Vec<usize>,
}

impl Stack {
    fn push(&mut self, v: Value, d: usize) -> Result<(), PickleError> {
        if d > MAX_DEPTH {
            return Err(PickleError::limit(format!("pickle nests deeper than {MAX_DEPTH} levels")));
        }
        if self.v.len() >= MAX_STACK {
            return Err(PickleError::limit("pickle stack too large"));
        }
        self.v.push(v);
        self.d.push(d);
        Ok(())
    }
    fn pop(&mut self) -> Result<(Value, usize), PickleError> {
        match (self.v.pop(), self.d.pop()) {
            (Some(v), Some(d)) => Ok((v, d)),
            _ => Err(PickleError::malformed("pickle stack underflow")),
        }
    }
    fn top(&self) -> Result<(&Value, usize), PickleError> {
        match (self.v.last(), self.d.last()) {
            (Some(v), Some(&d)) => Ok((v, d)),
            _ => Err(PickleError::malformed("pickle stack is empty")),
        }
    }
    fn mark(&mut self) -> Result<(), PickleError> {
        if self.marks.len() >= MAX_STACK {
            return Err(PickleError::limit("pickle has too many marks"));
        }
        self.marks.push(self.v.len());
        Ok(())
    }
    /// Everything above the last mark, and the deepest of it.
    fn pop_mark(&mut self) -> Result<(Vec<Value>, usize), PickleError> {
        let at = self.marks.pop().ok_or(PickleError::malformed("pickle MARK missing"))?;
        if at > self.v.len() {
            return Err(PickleError::malformed("pickle MARK beyond the stack"));
        }
        let d = self.d.split_off(at).into_iter().max().unwrap_or(0);
        Ok((self.v.split_off(at), d))
    }
    fn pop_n(&mut self, n: usize) -> Result<(Vec<Value>, usize), PickleError> {
        if self.v.len() < n {
            return Err(PickleError::malformed("pickle stack underflow"));
        }
        let at = self.v.len() - n;
        let d = self.d.split_off(at).into_iter().max().unwrap_or(0);
        Ok((self.v.split_off(at), d))
    }
    /// Add to the container on top (list items, or dict key/value pairs).
    fn extend_top(&mut self, items: Vec<Value>, depth: usize, what: &str) -> Result<(), PickleError> {
        let new_depth = self.d.last().copied().unwrap_or(0).max(depth + 1);
        if new_depth > MAX_DEPTH {
            return Err(PickleError::limit(format!("pickle nests deeper than {MAX_DEPTH} levels")));
        }
        match self.v.last_mut() {
            Some(Value::List(l)) if what == "list" => l.extend(items),
            Some(Value::Dict(d)) if what == "dict" => {
                if !items.len().is_multiple_of(2) {
                    return Err(PickleError::malformed("pickle SETITEMS with an odd count"));
                }
                let mut it = items.into_iter();
                while let (Some(k), Some(v)) = (it.next(), it.next()) {
                    d.push((k, v));
                }
            }
            other => return Err(PickleError::malformed(format!("pickle adds {what} items to {other:?}"))),
        }
        *self.d.last_mut().unwrap() = new_depth;
        Ok(())
    }
}

/// What copying a value costs, counting at most `cap`: one per node, and one per 8
/// bytes of its strings and byte strings (a 1 MB byte string copied is not one node).
/// Depth is bounded, so the recursion is too.
fn nodes(v: &Value, cap: usize) -> usize {
    let mut n = 1;
    let add = |c: &Value, n: &mut usize| {
        if *n <= cap {
            *n += nodes(c, cap - *n);
        }
    };
    match v {
        Value::Tuple(x) | Value::List(x) => x.iter().for_each(|c| add(c, &mut n)),
        Value::Dict(x) => x.iter().for_each(|(a, b)| {
            add(a, &mut n);
            add(b, &mut n)
        }),
        Value::Str(x) => n += x.len() / 8,
        Value::Bytes(x) => n += x.len() / 8,
        Value::Storage { key, .. } => n += key.len() / 8,
        Value::StoredTensor(t) => n += t.key.len() / 8 + t.size.len() + t.stride.len(),
        _ => {}
    }
    n
}

/// Charge a copy of `v` to `budget`, or refuse it.
fn charge(v: &Value, budget: &mut usize) -> Result<(), PickleError> {
    let n = nodes(v, *budget);
    if n > *budget {
        return Err(PickleError::limit("pickle expands far beyond its own size (memo copies); refused"));
    }
    *budget -= n;
    Ok(())
}

/// Run the restricted pickle machine over `bytes` and return the top value.
pub fn load(bytes: &[u8]) -> Result<Value, PickleError> {
    if bytes.len() > MAX_PICKLE_BYTES {
        return Err(PickleError::limit(format!(
            "pickle of {} bytes (at most {MAX_PICKLE_BYTES}: a state_dict needs far less)",
            bytes.len()
        )));
    }
    let mut r = Reader { b: bytes, pos: 0 };
    let mut st = Stack::default();
    let mut memo: HashMap<u32, (Value, usize)> = HashMap::new();
    // Memo puts and fetches copy values: a pickle that stores or fetches the same
    // container again and again (a "billion laughs") may copy only a few nodes per byte
    // of its own size, in memory and in time.
    let mut copy_budget = 16 * bytes.len() + 1024;
    loop {
        let at = r.pos;
        let op = r.u8()?;
        match op {
            0x80 => {
                let p = r.u8()?;
                if !(2..=5).contains(&p) {
                    return Err(PickleError::unsupported(format!("pickle protocol {p} is not supported (2 to 5)")));
                }
            }
            0x95 => {
                r.u64()?;
            }
            b'.' => return st.pop().map(|(v, _)| v),
            b'(' => st.mark()?,
            b'}' => st.push(Value::Dict(Vec::new()), 1)?,
            b']' => st.push(Value::List(Vec::new()), 1)?,
            b')' => st.push(Value::Tuple(Vec::new()), 1)?,
            b'N' => st.push(Value::None, 0)?,
            0x88 => st.push(Value::Bool(true), 0)?,
            0x89 => st.push(Value::Bool(false), 0)?,
            b'K' => st.push(Value::Int(r.u8()? as i64), 0)?,
            b'M' => st.push(Value::Int(r.u16()? as i64), 0)?,
            b'J' => st.push(Value::Int(r.u32()? as i32 as i64), 0)?,
            0x8a => {
                let n = r.u8()? as usize;
                if n > 8 {
                    return Err(PickleError::limit(format!("pickle LONG1 of {n} bytes does not fit 64 bits")));
                }
                let s = r.take(n)?;
                let mut v: i64 = if s.last().is_some_and(|&b| b & 0x80 != 0) { -1 } else { 0 };
                for &b in s.iter().rev() {
                    v = (v << 8) | b as i64;
                }
                st.push(Value::Int(v), 0)?;
            }
            b'G' => st.push(Value::Float(f64::from_be_bytes(r.take(8)?.try_into().unwrap())), 0)?,
            b'X' => {
                let n = r.u32()? as usize;
                let s = r.str(n)?;
                st.push(Value::Str(s), 0)?;
            }
            0x8c => {
                let n = r.u8()? as usize;
                let s = r.str(n)?;
                st.push(Value::Str(s), 0)?;
            }
            0x8d => {
                let n = usize::try_from(r.u64()?).map_err(|_| PickleError::limit("pickle string length overflows"))?;
                let s = r.str(n)?;
                st.push(Value::Str(s), 0)?;
            }
            b'C' => {
                let n = r.u8()? as usize;
                st.push(Value::Bytes(r.take(n)?.to_vec()), 0)?;
            }
            b'B' => {
                let n = r.u32()? as usize;
                st.push(Value::Bytes(r.take(n)?.to_vec()), 0)?;
            }
            b'c' => {
                let m = r.line()?.to_string();
                let n = r.line()?;
                st.push(Value::Global(global(&m, n)?), 0)?;
            }
            0x93 => {
                let (n, _) = st.pop()?;
                let (m, _) = st.pop()?;
                match (m, n) {
                    (Value::Str(m), Value::Str(n)) => st.push(Value::Global(global(&m, &n)?), 0)?,
                    _ => return Err(PickleError::malformed("pickle STACK_GLOBAL without two strings")),
                }
            }
            b'q' | b'r' | 0x94 => {
                let k = match op {
                    b'q' => r.u8()? as u32,
                    b'r' => r.u32()?,
                    _ => memo.len() as u32,
                };
                if memo.len() >= MAX_MEMO {
                    return Err(PickleError::limit("pickle memo too large"));
                }
                let (v, d) = st.top()?;
                charge(v, &mut copy_budget)?;
                memo.insert(k, (v.clone(), d));
            }
            b'h' | b'j' => {
                let k = if op == b'h' { r.u8()? as u32 } else { r.u32()? };
                let (v, d) =
                    memo.get(&k).ok_or_else(|| PickleError::malformed(format!("pickle memo {k} is not set")))?;
                charge(v, &mut copy_budget)?;
                st.push(v.clone(), *d)?;
            }
            b't' => {
                let (items, d) = st.pop_mark()?;
                st.push(Value::Tuple(items), d + 1)?;
            }
            0x85..=0x87 => {
                let (items, d) = st.pop_n((op - 0x84) as usize)?;
                st.push(Value::Tuple(items), d + 1)?;
            }
            b'a' => {
                let (v, d) = st.pop()?;
                st.extend_top(vec![v], d, "list")?;
            }
            b'e' => {
                let (items, d) = st.pop_mark()?;
                st.extend_top(items, d, "list")?;
            }
            b's' => {
                let (v, dv) = st.pop()?;
                let (k, dk) = st.pop()?;
                st.extend_top(vec![k, v], dk.max(dv), "dict")?;
            }
            b'u' => {
                let (items, d) = st.pop_mark()?;
                st.extend_top(items, d, "dict")?;
            }
            b'R' => {
                let (args, _) = st.pop()?;
                let (f, _) = st.pop()?;
                match (f, args) {
                    (Value::Global(g), Value::Tuple(a)) => {
                        let v = reduce(g, a)?;
                        let d = if matches!(v, Value::Dict(_)) { 1 } else { 0 };
                        st.push(v, d)?;
                    }
                    (f, a) => return Err(PickleError::malformed(format!("pickle REDUCE of {f:?} with {a:?}"))),
                }
            }
            // BUILD: state for an object. A state_dict's OrderedDict carries
            // `_metadata` (module versions), which inference does not need.
            b'b' => {
                st.pop()?;
                match st.top()?.0 {
                    Value::Dict(_) | Value::StoredTensor(_) => {}
                    other => return Err(PickleError::malformed(format!("pickle BUILD on {other:?}"))),
                }
            }
            b'Q' => {
                let (pid, _) = st.pop()?;
                let Value::Tuple(t) = pid else {
                    return Err(PickleError::malformed(format!("persistent id {pid:?} is not a tuple")));
                };
                match t.as_slice() {
                    [Value::Str(kind), Value::Global(Global::Storage(dtype)), Value::Str(key), _location, numel]
                        if kind == "storage" =>
                    {
                        let numel = usize_of(numel, "storage size")?;
                        st.push(Value::Storage { dtype: *dtype, key: key.clone(), numel }, 0)?;
                    }
                    other => {
                        return Err(PickleError::malformed(format!("persistent id {other:?} is not a torch storage")))
                    }
                }
            }
            _ => {
                return Err(PickleError::unsupported(format!(
                    "pickle opcode 0x{op:02x} at byte {at} is not supported in a state_dict"
                )))
            }
        }
    }
}
