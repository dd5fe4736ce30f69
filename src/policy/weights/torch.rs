//! PyTorch `torch.save` files, read with Burn's `pytorch-reader`.

use super::{f32s, f64s_as_f32, insert_checked, Raw, WeightsError};
use std::path::Path;

/// The two-line conversion of a CleanRL `.cleanrl_model` (a tuple at the root) to a `.pt`
/// with a dict at the root, which this loader reads.
pub const CLEANRL_TUPLE_CONVERSION: &str = "python -c \"import sys, torch; \
torch.save(dict(zip(['actor', 'qf1', 'qf2'], torch.load(sys.argv[1]))), sys.argv[2])\" \
run.cleanrl_model model.pt";

/// The tensors of a PyTorch checkpoint (`torch.save` of a dict; nested dicts and lists
/// flatten with dots: `qfs.0.net.0.weight`), read with Burn's `pytorch-reader`, plus the
/// `obs_rms.epsilon` float when the checkpoint has one.
pub(super) fn parse_pytorch(path: &Path) -> Result<(Raw, Option<f64>), WeightsError> {
    use pytorch_reader::{DType, PickleValue, PytorchError, PytorchReader};
    let convert = |e: PytorchError| match e {
        PytorchError::InvalidFormat(m) if m.contains("found tuple") => {
            WeightsError::Unsupported(format!(
                "{m}. A CleanRL `.cleanrl_model` holds the tuple (actor, qf1, qf2); \
                 convert it to a dict first: {CLEANRL_TUPLE_CONVERSION}"
            ))
        }
        PytorchError::Io(e) if e.kind() == std::io::ErrorKind::NotFound => WeightsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        },
        other => WeightsError::Malformed(format!("PyTorch file {}: {other}", path.display())),
    };
    let reader = PytorchReader::new(path).map_err(convert)?;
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
                    key: key.clone(),
                    dtype: format!("{other:?}"),
                })
            }
        };
        insert_checked(&mut raw, key.clone(), t.shape().to_vec(), values)?;
    }
    let epsilon = if raw.contains_key("obs_rms.mean") {
        match PytorchReader::read_pickle_data(path, Some("obs_rms")).map_err(convert)? {
            PickleValue::Dict(d) => match d.get("epsilon") {
                Some(PickleValue::Float(e)) => Some(*e),
                Some(PickleValue::Int(e)) => Some(*e as f64),
                _ => None,
            },
            _ => None,
        }
    } else {
        None
    };
    Ok((raw, epsilon))
}
