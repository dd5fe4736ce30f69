//! `pachs inspect`: a model's outputs for one observation.

use clap::Args;
use pachs::policy::backend::BackendChoice;
use pachs::policy::network::NetworkProposer;
use pachs::policy::weights::Layout;
use serde_json::json;

pub(crate) fn inspect(
    weights_path: &std::path::Path,
    layout: &str,
    obs: &[f32],
    action: Option<&[f32]>,
    backend: &str,
    json_out: bool,
) -> Result<(), String> {
    let layout: Layout = layout
        .parse()
        .map_err(|e: pachs::policy::weights::WeightsError| e.to_string())?;
    let backend: BackendChoice = backend
        .parse()
        .map_err(|e: pachs::policy::PolicyError| e.to_string())?;
    let p = NetworkProposer::load(weights_path, layout, backend).map_err(|e| e.to_string())?;
    let cfg = p.config();
    if obs.len() != cfg.obs_dim {
        return Err(format!(
            "--obs has {} values, the model takes {}",
            obs.len(),
            cfg.obs_dim
        ));
    }
    if let Some(a) = action {
        if a.len() != cfg.act_dim {
            return Err(format!(
                "--action has {} values, the model takes {}",
                a.len(),
                cfg.act_dim
            ));
        }
    }
    if !obs
        .iter()
        .chain(action.unwrap_or(&[]))
        .all(|v| v.is_finite())
    {
        return Err("--obs and --action must be finite".into());
    }
    // The networks see the normalised observation, as in planning (and as ManiSkill's
    // `actor(obs_rms.normalize(obs))`).
    let input = p.network_input(obs);
    let ins = p.model().inspect(cfg, &p.device().device, &input, action);
    if json_out {
        println!(
            "{}",
            json!({"weights": weights_path.display().to_string(), "backend": p.device().name, "config": cfg,
                   "obs_normalised": p.obs_norm().is_some(), "network_input": input, "inspection": ins})
        );
    } else {
        if p.obs_norm().is_some() {
            println!("observation normalised to {input:?}");
        }
        println!(
            "mean action {:?}, log-std {:?}, Q1 {:.6}, Q2 {:.6} at {:?}",
            ins.mean_action, ins.log_std, ins.q1, ins.q2, ins.action
        );
    }
    Ok(())
}

/// Flags of `pachs inspect`.
#[derive(Args, Debug)]
pub struct InspectArgs {
    /// Weights: safetensors or a PyTorch `.pt` (a model card beside it is used when
    /// present). The observation is normalised as the card or the checkpoint says.
    #[arg(long)]
    pub weights: std::path::PathBuf,
    /// Key layout: pachs, cleanrl, maniskill.
    #[arg(long, default_value = "pachs")]
    pub layout: String,
    /// Observation v1,v2,...
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub obs: Vec<f32>,
    /// Action a1,... (default: the mean action).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub action: Option<Vec<f32>>,
    /// Backend: auto, wgpu, cpu.
    #[arg(long, default_value = "cpu")]
    pub backend: String,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pachs inspect`.
pub fn run(a: &InspectArgs) -> Result<(), String> {
    inspect(
        &a.weights,
        &a.layout,
        &a.obs,
        a.action.as_deref(),
        &a.backend,
        a.json,
    )
}
