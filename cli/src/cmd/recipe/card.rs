//! `pachs recipe set-card`: edit a model card's fields, checked as the commands load it.

use super::SetCardArgs;
use pachs::policy::weights::ModelCard;
use serde_json::{json, Value};

/// Sets `key` (dotted: `search.std_scale`) in `v` to `value`, making the objects on the way
/// (a `null` on the way becomes an object).
fn set_path(v: &mut Value, key: &str, value: Value) -> Result<(), String> {
    let mut at = v;
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("--set {key}: an empty part in the key"));
    }
    for p in &parts[..parts.len() - 1] {
        if at.is_null() {
            *at = json!({});
        }
        let obj = at
            .as_object_mut()
            .ok_or_else(|| format!("--set {key}: `{p}` is inside a value that is not an object"))?;
        at = obj.entry(p.to_string()).or_insert_with(|| json!({}));
    }
    if at.is_null() {
        *at = json!({});
    }
    let obj = at
        .as_object_mut()
        .ok_or_else(|| format!("--set {key}: its parent is not an object"))?;
    obj.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// `pachs recipe set-card`: the fields set, the edits listed in the card's
/// `provenance.card_edits`, the card checked and written; the model (with its ensemble) must
/// then load as the commands load it, else the old card is put back.
pub(super) fn set_card_cmd(a: &SetCardArgs) -> Result<(), String> {
    let path = if a.card.extension().is_some_and(|e| e == "safetensors") {
        ModelCard::path_for(&a.card)
    } else {
        a.card.clone()
    };
    let old = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut v: Value =
        serde_json::from_str(&old).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut edits = Vec::new();
    for s in &a.sets {
        let (key, raw) = s
            .split_once('=')
            .ok_or_else(|| format!("--set {s}: expected KEY=VALUE"))?;
        let value = serde_json::from_str(raw).unwrap_or_else(|_| Value::String(raw.into()));
        edits.push(json!(format!("{key} = {value}")));
        set_path(&mut v, key, value)?;
    }
    let mut card: ModelCard =
        serde_json::from_value(v).map_err(|e| format!("{}: {e}", path.display()))?;
    card.check().map_err(|e| e.to_string())?;
    if let Some(s) = &card.search {
        s.check().map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let log = card
        .provenance
        .entry("card_edits".into())
        .or_insert_with(|| json!([]));
    match log.as_array_mut() {
        Some(list) => list.extend(edits),
        None => {
            return Err(format!(
                "{}: provenance.card_edits is not a list",
                path.display()
            ))
        }
    }
    card.save(&path).map_err(|e| e.to_string())?;
    let weights = path.with_extension("safetensors");
    if let Err(e) = pachs::models::check_model_for(&weights, &card.domain) {
        std::fs::write(&path, old).map_err(|e| format!("{}: {e}", path.display()))?;
        return Err(format!("{e} (the card is left as it was)"));
    }
    println!("{}: set {}", path.display(), a.sets.join(", "));
    Ok(())
}
