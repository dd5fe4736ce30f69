//! PyTorch `torch.save` files, read with Burn's `pytorch-reader`.

use super::{f32s, f64s_as_f32, insert_checked, Raw, WeightsError};
use pytorch_reader::{DType, PickleValue, PytorchError, PytorchReader};
use std::path::Path;

/// The two-line conversion of a CleanRL `.cleanrl_model` (a tuple at the root) to a `.pt`
/// with a dict at the root. The loader reads the tuple itself from a ZIP checkpoint (what
/// `torch.save` writes since PyTorch 1.6); a pre-1.6 tuple file still needs this.
pub const CLEANRL_TUPLE_CONVERSION: &str = "python -c \"import sys, torch; \
torch.save(dict(zip(['actor', 'qf1', 'qf2'], torch.load(sys.argv[1]))), sys.argv[2])\" \
run.cleanrl_model model.pt";

/// The names CleanRL's `sac_continuous_action.py` gives the three state dicts it saves as a
/// tuple, `torch.save((actor.state_dict(), qf1.state_dict(), qf2.state_dict()), path)`.
const CLEANRL_TUPLE_NAMES: [&str; 3] = ["actor", "qf1", "qf2"];

/// The key under which [`wrap_tuple_root`] files the original root.
const WRAPPED_ROOT: &str = "root";

/// The tensors of a PyTorch checkpoint (`torch.save` of a dict; nested dicts and lists
/// flatten with dots: `qfs.0.net.0.weight`), read with Burn's `pytorch-reader`, plus the
/// `obs_rms.epsilon` float when the checkpoint has one.
pub(super) fn parse_pytorch(path: &Path) -> Result<(Raw, Option<f64>), WeightsError> {
    match PytorchReader::new(path) {
        Ok(reader) => {
            let raw = read_tensors(&reader, path, |k| Ok(k.to_string()))?;
            let epsilon = if raw.contains_key("obs_rms.mean") {
                obs_rms_epsilon(path)?
            } else {
                None
            };
            Ok((raw, epsilon))
        }
        Err(PytorchError::InvalidFormat(m)) if m.contains("found tuple") => {
            Ok((parse_cleanrl_tuple(path, &m)?, None))
        }
        Err(e) => Err(convert(path, e)),
    }
}

fn convert(path: &Path, e: PytorchError) -> WeightsError {
    match e {
        PytorchError::Io(e) if e.kind() == std::io::ErrorKind::NotFound => WeightsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        },
        other => WeightsError::Malformed(format!("PyTorch file {}: {other}", path.display())),
    }
}

/// The reader's tensors as f32, sorted by key, each key renamed by `rename`.
fn read_tensors(
    reader: &PytorchReader,
    path: &Path,
    rename: impl Fn(&str) -> Result<String, WeightsError>,
) -> Result<Raw, WeightsError> {
    let mut raw = Raw::new();
    let mut tensors: Vec<_> = reader.tensors().iter().collect();
    tensors.sort_by(|a, b| a.0.cmp(b.0));
    for (key, t) in tensors {
        let bytes = t.read().map_err(|e| {
            WeightsError::Malformed(format!("PyTorch file {}: {e}", path.display()))
        })?;
        let values = match t.dtype() {
            DType::F32 => f32s(&bytes),
            DType::F64 => f64s_as_f32(&bytes),
            other => {
                return Err(WeightsError::Dtype {
                    key: rename(key)?,
                    dtype: format!("{other:?}"),
                })
            }
        };
        insert_checked(&mut raw, rename(key)?, t.shape().to_vec(), values)?;
    }
    Ok(raw)
}

/// ManiSkill's `obs_rms.epsilon`, a float beside the tensors.
fn obs_rms_epsilon(path: &Path) -> Result<Option<f64>, WeightsError> {
    Ok(
        match PytorchReader::read_pickle_data(path, Some("obs_rms"))
            .map_err(|e| convert(path, e))?
        {
            PickleValue::Dict(d) => match d.get("epsilon") {
                Some(PickleValue::Float(e)) => Some(*e),
                Some(PickleValue::Int(e)) => Some(*e as f64),
                _ => None,
            },
            _ => None,
        },
    )
}

/// A checkpoint whose root is a tuple: CleanRL's `(actor, qf1, qf2)` of state dicts. The
/// reader takes only a dict at the root, so the archive is copied to a temporary file with
/// its `data.pkl` wrapped ([`wrap_tuple_root`]); the tensors come back as `root.0.fc1.weight`
/// and are renamed `actor.fc1.weight` ([`CLEANRL_TUPLE_NAMES`]). A tuple of another length,
/// or a pre-1.6 (non-ZIP) file, is refused with the conversion to run instead.
fn parse_cleanrl_tuple(path: &Path, found: &str) -> Result<Raw, WeightsError> {
    let unsupported = |why: String| {
        WeightsError::Unsupported(format!(
            "{why}. A CleanRL `.cleanrl_model` holds the tuple (actor, qf1, qf2); \
             convert it to a dict first: {CLEANRL_TUPLE_CONVERSION}"
        ))
    };
    let malformed =
        |e: String| WeightsError::Malformed(format!("PyTorch file {}: {e}", path.display()));
    let mut head = [0u8; 4];
    let is_zip = std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
        .is_ok()
        && head == *b"PK\x03\x04";
    if !is_zip {
        return Err(unsupported(format!(
            "{found} in a pre-1.6 (non-ZIP) PyTorch file, which this loader reads only with a dict at the root"
        )));
    }
    let copy = tempfile::NamedTempFile::new().map_err(|e| WeightsError::Io {
        path: std::env::temp_dir().display().to_string(),
        reason: e.to_string(),
    })?;
    let out = copy.as_file().try_clone().map_err(|e| WeightsError::Io {
        path: copy.path().display().to_string(),
        reason: e.to_string(),
    })?;
    rewrite_archive(path, out).map_err(malformed)?;
    let len = match PytorchReader::read_pickle_data(copy.path(), Some(WRAPPED_ROOT)) {
        Ok(PickleValue::List(items)) => items.len(),
        Ok(_) => 0,
        Err(e) => return Err(convert(path, e)),
    };
    if len != CLEANRL_TUPLE_NAMES.len() {
        return Err(unsupported(format!(
            "{found} of {len} entries, not CleanRL's three"
        )));
    }
    let reader = PytorchReader::new(copy.path()).map_err(|e| convert(path, e))?;
    let mut roots: Vec<String> = reader
        .keys()
        .iter()
        .filter_map(|k| k.split('.').nth(1).map(str::to_string))
        .collect();
    roots.sort();
    roots.dedup();
    if roots != ["0", "1", "2"] {
        return Err(unsupported(format!(
            "{found} whose entries with tensors are {roots:?}, not CleanRL's three"
        )));
    }
    read_tensors(&reader, path, |key| {
        let rest = key
            .strip_prefix(WRAPPED_ROOT)
            .and_then(|k| k.strip_prefix('.'))
            .ok_or_else(|| malformed(format!("unexpected key `{key}` in the tuple")))?;
        let (index, name) = rest.split_once('.').unwrap_or((rest, ""));
        let i: usize = index
            .parse()
            .map_err(|_| malformed(format!("key `{key}`")))?;
        Ok(format!("{}.{name}", CLEANRL_TUPLE_NAMES[i]))
    })
}

/// Copies the ZIP checkpoint at `from` into `out`, every entry byte for byte except `data.pkl`,
/// which [`wrap_tuple_root`] rewrites (stored uncompressed).
fn rewrite_archive(from: &Path, out: std::fs::File) -> Result<(), String> {
    use std::io::{Read, Write};
    use zip::write::SimpleFileOptions;
    let file = std::fs::File::open(from).map_err(|e| e.to_string())?;
    let mut archive =
        zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(|e| e.to_string())?;
    // The shortest `…data.pkl`, as the reader picks it.
    let names = archive
        .file_names()
        .map(|n| n.map(|n| n.into_owned()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    let pkl = names
        .into_iter()
        .filter(|n| {
            n.strip_suffix("data.pkl")
                .is_some_and(|r| r.is_empty() || r.ends_with('/'))
        })
        .min_by_key(|n| n.len())
        .ok_or("no data.pkl entry in the ZIP archive")?;
    let mut pickle = Vec::new();
    archive
        .by_name(&pkl)
        .map_err(|e| e.to_string())?
        .take(pytorch_reader::MAX_PICKLE_SIZE + 1)
        .read_to_end(&mut pickle)
        .map_err(|e| e.to_string())?;
    if pickle.len() as u64 > pytorch_reader::MAX_PICKLE_SIZE {
        return Err(format!(
            "{pkl} is larger than {} bytes",
            pytorch_reader::MAX_PICKLE_SIZE
        ));
    }
    let wrapped = wrap_tuple_root(&pickle)?;
    let mut writer = zip::ZipWriter::new(std::io::BufWriter::new(out));
    for i in 0..archive.len() {
        let entry = archive.by_index_raw(i).map_err(|e| e.to_string())?;
        if entry.name().map_err(|e| e.to_string())? != pkl.as_str() {
            writer.raw_copy_file(entry).map_err(|e| e.to_string())?;
        }
    }
    let stored = SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    writer.start_file(&pkl, stored).map_err(|e| e.to_string())?;
    writer.write_all(&wrapped).map_err(|e| e.to_string())?;
    writer
        .finish()
        .map_err(|e| e.to_string())?
        .flush()
        .map_err(|e| e.to_string())
}

/// Makes a pickle whose root is `{"root": <the original root>}`: after the `PROTO` header it
/// pushes an empty dict and the key, then runs the original opcodes, which leave their root on
/// the stack, and closes with `SETITEM` and `STOP`. Nothing inside is re-encoded, so memo
/// indices and persistent ids (the tensors' storages) stay as they were.
fn wrap_tuple_root(pickle: &[u8]) -> Result<Vec<u8>, String> {
    const PROTO: u8 = 0x80;
    const EMPTY_DICT: u8 = b'}';
    const BINUNICODE: u8 = b'X';
    const SETITEM: u8 = b's';
    const STOP: u8 = b'.';
    let header = if pickle.first() == Some(&PROTO) { 2 } else { 0 };
    let body = pickle
        .get(header..)
        .and_then(|b| b.strip_suffix(&[STOP]))
        .ok_or("data.pkl does not end with STOP")?;
    let mut out = Vec::with_capacity(pickle.len() + 16);
    out.extend_from_slice(&pickle[..header]);
    out.push(EMPTY_DICT);
    out.push(BINUNICODE);
    out.extend_from_slice(&(WRAPPED_ROOT.len() as u32).to_le_bytes());
    out.extend_from_slice(WRAPPED_ROOT.as_bytes());
    out.extend_from_slice(body);
    out.extend_from_slice(&[SETITEM, STOP]);
    Ok(out)
}
