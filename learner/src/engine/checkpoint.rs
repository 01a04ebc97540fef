//! Checkpoints: everything a run needs to continue, in one safetensors file
//! (`checkpoint.safetensors` in the run directory), written atomically (write, sync, then
//! rename over the previous one).
//!
//! Tensors (little-endian, row-major):
//! - `online.<k>.weight` `[out, in]` and `online.<k>.bias` `[out]` (f32) for k = 0, 2, 4, ...:
//!   exactly the `state_dict` of PyTorch's `nn.Sequential(Linear, ReLU, ..., Linear)`, with
//!   the prefix `online.`; `target.*` likewise for the target network;
//! - `adam.m`, `adam.v` `[P]` (f32): Adam's moments over the flat parameter vector;
//! - optionally `replay.obs`, `replay.next_obs` `[N, 4]` (f32), `replay.action` `[N]` (u32),
//!   `replay.reward` `[N]` (f32), `replay.terminated`, `replay.truncated` `[N]` (u8),
//!   `replay.steps` `[N]` (u16, the env steps each spans; absent in older checkpoints,
//!   which hold single steps) and, for prioritized replay, `replay.priority` `[N]` (f64,
//!   the stored `p^alpha`).
//!
//! The metadata holds `format` (`dqn-shm-checkpoint`), `format_version`, `state` (a JSON
//! object with the resolved config, counters, random-generator states and the engine's
//! own state; see [`CheckpointState`]), and checksums: `state_crc32c` (CRC-32C of the
//! state text) and `tensor_crc32c` (a JSON object of tensor name -> CRC-32C of its bytes),
//! both 8 hex digits, all verified on load.

use crate::config::TrainConfig;
use crate::engine::agent::AgentState;
use crate::engine::recorder::{BestEval, RecorderState};
use crate::engine::state::EngineState;
use crate::replay::{ReplayKind, ReplaySnapshot};
use crate::rundir::{IoError, RunDir};
use dqn_nn::{Head, NetShape, QNetwork};
use dqn_rollout::seed::Rng;
use dqn_wire::{RecordLayout, Records, Transition};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The checkpoint's file name inside a run directory.
pub const FILE_NAME: &str = "checkpoint.safetensors";
/// The metadata `format` value.
pub const FORMAT: &str = "dqn-shm-checkpoint";
/// The metadata `format_version` this build reads and writes.
pub const FORMAT_VERSION: u32 = 2;

/// Why a checkpoint could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file could not be read (missing, unreadable).
    #[error("cannot read checkpoint {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a checkpoint of this program, or is damaged.
    #[error("{} is not a usable checkpoint: {msg}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// The checkpoint is valid but does not fit (another version, network shape, ...).
    #[error("incompatible checkpoint {}: {msg}", path.display())]
    Incompatible {
        /// The file.
        path: PathBuf,
        /// What does not fit.
        msg: String,
    },
    /// Encoding the checkpoint failed.
    #[error("encoding checkpoint {}: {msg}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// What failed.
        msg: String,
    },
    /// Writing failed.
    #[error("writing the checkpoint: {0}")]
    Write(#[from] IoError),
}

impl CheckpointError {
    /// A maker of [`Self::Format`] errors of the file `path`.
    fn format_at(path: &Path) -> impl Fn(String) -> Self + Copy + '_ {
        move |msg| Self::Format {
            path: path.to_path_buf(),
            msg,
        }
    }

    /// A maker of [`Self::Read`] errors of the file `path`.
    fn read_at(path: &Path) -> impl Fn(std::io::Error) -> Self + Copy + '_ {
        move |source| Self::Read {
            path: path.to_path_buf(),
            source,
        }
    }

    /// True when the checkpoint given is the problem (missing, damaged, does not fit),
    /// not the writing of one.
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            Self::Read { .. } | Self::Format { .. } | Self::Incompatible { .. }
        )
    }
}

/// The metadata `state` object.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckpointState {
    /// The run's resolved config.
    pub config: TrainConfig,
    /// Gradient steps taken.
    pub updates: u64,
    /// Transitions inserted into replay.
    pub inserted: u64,
    /// Adam's step count.
    pub adam_steps: u64,
    /// The replay-sampling stream.
    pub replay_rng: Rng,
    /// Replay contents were saved.
    pub replay_saved: bool,
    /// The slot the next transition goes to.
    pub replay_next: usize,
    /// PER's running maximum priority.
    pub replay_max_priority: f64,
    /// The recorder's counts.
    pub recorder: RecorderState,
    /// The engine's own state.
    pub engine: EngineState,
    /// Updates that were due and not yet done.
    #[serde(default)]
    pub updates_owed: u64,
}

/// A whole checkpoint in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// The run's resolved config.
    pub config: TrainConfig,
    /// Networks, optimiser, counters, replay.
    pub agent: AgentState,
    /// The recorder's counts.
    pub recorder: RecorderState,
    /// The engine's own state.
    pub engine: EngineState,
    /// Updates that were due and not yet done.
    pub updates_owed: u64,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn u32_bytes(v: impl Iterator<Item = u32>) -> Vec<u8> {
    v.flat_map(|x| x.to_le_bytes()).collect()
}

/// One tensor to write: name, dtype, shape, bytes.
type Owned = (String, Dtype, Vec<usize>, Vec<u8>);

fn net_tensors(prefix: &str, shape: &NetShape, params: &[f32], out: &mut Vec<Owned>) {
    for (l, layer) in shape.layers().iter().enumerate() {
        let k = 2 * l;
        out.push((
            format!("{prefix}{k}.weight"),
            Dtype::F32,
            vec![layer.fan_out, layer.fan_in],
            f32_bytes(&params[layer.weights()]),
        ));
        out.push((
            format!("{prefix}{k}.bias"),
            Dtype::F32,
            vec![layer.fan_out],
            f32_bytes(&params[layer.bias()]),
        ));
    }
}

/// The replay's tensors: observations as `[n, D]`, the run's width, not the padding.
fn replay_tensors(r: &ReplaySnapshot, prioritized: bool, out: &mut Vec<Owned>) {
    let t = &r.transitions;
    let (n, dim) = (t.len(), t.layout().dim());
    let obs = |next: bool| -> Vec<u8> {
        let mut bytes = Vec::with_capacity(4 * n * dim);
        for x in t.iter() {
            let values = if next { x.next_obs() } else { x.obs() };
            bytes.extend(values.iter().flat_map(|v| v.to_le_bytes()));
        }
        bytes
    };
    out.push(("replay.obs".into(), Dtype::F32, vec![n, dim], obs(false)));
    out.push((
        "replay.next_obs".into(),
        Dtype::F32,
        vec![n, dim],
        obs(true),
    ));
    out.push((
        "replay.action".into(),
        Dtype::U32,
        vec![n],
        u32_bytes(t.iter().map(|x| x.action())),
    ));
    out.push((
        "replay.reward".into(),
        Dtype::F32,
        vec![n],
        f32_bytes(&t.iter().map(|x| x.reward()).collect::<Vec<_>>()),
    ));
    out.push((
        "replay.terminated".into(),
        Dtype::U8,
        vec![n],
        t.iter().map(|x| x.terminated()).collect(),
    ));
    out.push((
        "replay.truncated".into(),
        Dtype::U8,
        vec![n],
        t.iter().map(|x| x.truncated()).collect(),
    ));
    out.push((
        "replay.steps".into(),
        Dtype::U16,
        vec![n],
        t.iter().flat_map(|x| x.steps().to_le_bytes()).collect(),
    ));
    if prioritized {
        out.push((
            "replay.priority".into(),
            Dtype::F64,
            vec![n],
            f64_bytes(&r.priorities),
        ));
    }
}

/// Writes `ck` into the run directory `dir` atomically; returns the file's path.
pub fn write(dir: &RunDir, ck: &Checkpoint) -> Result<PathBuf, CheckpointError> {
    let path = dir.path().join(FILE_NAME);
    let encode = |msg: String| CheckpointError::Encode {
        path: path.clone(),
        msg,
    };
    let shape = ck
        .config
        .hyper
        .net_shape()
        .map_err(|e| encode(e.to_string()))?;
    let mut owned = Vec::new();
    net_tensors("online.", &shape, &ck.agent.online, &mut owned);
    net_tensors("target.", &shape, &ck.agent.target, &mut owned);
    let p = ck.agent.adam_m.len();
    owned.push((
        "adam.m".into(),
        Dtype::F32,
        vec![p],
        f32_bytes(&ck.agent.adam_m),
    ));
    owned.push((
        "adam.v".into(),
        Dtype::F32,
        vec![p],
        f32_bytes(&ck.agent.adam_v),
    ));
    if let Some(r) = &ck.agent.replay {
        replay_tensors(r, ck.config.hyper.replay == ReplayKind::Per, &mut owned);
    }
    let state = CheckpointState {
        config: ck.config.clone(),
        updates: ck.agent.updates,
        inserted: ck.agent.inserted,
        adam_steps: ck.agent.adam_steps,
        replay_rng: ck.agent.rng.clone(),
        replay_saved: ck.agent.replay.is_some(),
        replay_next: ck.agent.replay.as_ref().map_or(0, |r| r.next),
        replay_max_priority: ck.agent.replay.as_ref().map_or(0.0, |r| r.max_priority),
        recorder: ck.recorder.clone(),
        engine: ck.engine.clone(),
        updates_owed: ck.updates_owed,
    };
    let state = serde_json::to_string(&state).map_err(|e| encode(e.to_string()))?;
    let meta = HashMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("format_version".to_string(), FORMAT_VERSION.to_string()),
        ("state_crc32c".to_string(), checksum(state.as_bytes())),
        ("state".to_string(), state),
    ]);
    write_file(dir, FILE_NAME, &owned, meta)
}

/// Writes `tensors` and `meta` (to which it adds `tensor_crc32c`) as the safetensors
/// file `name` in `dir`, atomically.
fn write_file(
    dir: &RunDir,
    name: &str,
    tensors: &[Owned],
    mut meta: HashMap<String, String>,
) -> Result<PathBuf, CheckpointError> {
    let encode = |msg: String| CheckpointError::Encode {
        path: dir.path().join(name),
        msg,
    };
    let checksums: BTreeMap<&str, String> = tensors
        .iter()
        .map(|(name, _, _, data)| (name.as_str(), checksum(data)))
        .collect();
    meta.insert(
        "tensor_crc32c".to_string(),
        serde_json::to_string(&checksums).map_err(|e| encode(e.to_string()))?,
    );
    let views = tensors
        .iter()
        .map(|(name, dtype, shape, data)| {
            TensorView::new(*dtype, shape.clone(), data).map(|v| (name.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| encode(e.to_string()))?;
    let bytes = safetensors::serialize(views, Some(meta)).map_err(|e| encode(e.to_string()))?;
    Ok(dir.write_atomically(name, |f| f.write_all(&bytes))?)
}

/// The file of the best policy inside a run directory.
pub const BEST_FILE_NAME: &str = "best.safetensors";
/// The metadata `format` value of a policy file.
pub const POLICY_FORMAT: &str = "dqn-shm-policy";

/// Writes the network `net` as `best.safetensors` (atomically): the tensors are the
/// `state_dict` of PyTorch's `nn.Sequential(Linear, ReLU, ..., Linear)` without a prefix
/// (`0.weight`, `0.bias`, `2.weight`, ...), so `load_state_dict` takes it as is; the
/// metadata names the head (`q` or `dueling`), says where the policy came from and holds
/// CRC-32C checksums like a checkpoint's.
pub fn write_policy(
    dir: &RunDir,
    net: &QNetwork,
    origin: &BestEval,
) -> Result<PathBuf, CheckpointError> {
    let mut owned = Vec::new();
    net_tensors("", net.shape(), net.params(), &mut owned);
    let meta = HashMap::from([
        ("format".to_string(), POLICY_FORMAT.to_string()),
        ("head".to_string(), net.shape().head().name().to_string()),
        ("env_step".to_string(), origin.env_step.to_string()),
        ("updates".to_string(), origin.updates.to_string()),
        (
            "eval_mean_return".to_string(),
            origin.mean_return.to_string(),
        ),
    ]);
    write_file(dir, BEST_FILE_NAME, &owned, meta)
}

/// The CRC-32C of `bytes`, as 8 hex digits.
fn checksum(bytes: &[u8]) -> String {
    format!("{:08x}", crc32c::crc32c(bytes))
}

/// Decodes little-endian values of `N` bytes each.
fn le_values<T, const N: usize>(bytes: &[u8], from: fn([u8; N]) -> T) -> Vec<T> {
    bytes
        .chunks_exact(N)
        .map(|c| {
            let mut a = [0u8; N];
            a.copy_from_slice(c);
            from(a)
        })
        .collect()
}

/// The tensors and metadata of the safetensors file `bytes`, whose metadata must say it
/// is of `expected` format; a refusal in words.
fn open_file<'b>(
    bytes: &'b [u8],
    expected: &str,
) -> Result<(SafeTensors<'b>, HashMap<String, String>), String> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
    let meta = header.metadata().clone().ok_or("no metadata")?;
    if meta.get("format").map(String::as_str) != Some(expected) {
        return Err(format!("metadata format is not {expected}"));
    }
    Ok((st, meta))
}

/// Checks every tensor of `st` against the checksums in the metadata `meta`.
fn check_tensor_sums(st: &SafeTensors<'_>, meta: &HashMap<String, String>) -> Result<(), String> {
    let sums: BTreeMap<String, String> = serde_json::from_str(
        meta.get("tensor_crc32c")
            .ok_or_else(|| "no tensor checksums in the metadata".to_string())?,
    )
    .map_err(|e| format!("tensor checksums: {e}"))?;
    for (name, view) in st.tensors() {
        if sums.get(&name) != Some(&checksum(view.data())) {
            return Err(format!(
                "tensor {name} fails its checksum: the file is damaged"
            ));
        }
    }
    Ok(())
}

/// A policy file's network and where it came from.
#[derive(Debug, Clone)]
pub struct Policy {
    /// The network.
    pub net: QNetwork,
    /// Env steps of the run when the network was saved (the best evaluation's).
    pub env_step: Option<u64>,
    /// The mean return of the evaluation that made it the best.
    pub eval_mean_return: Option<f64>,
}

/// Largest safetensors header read to tell a file's format.
const MAX_HEADER_BYTES: u64 = 100 << 20;

/// The metadata `format` of the safetensors file `path` (e.g. [`FORMAT`] or
/// [`POLICY_FORMAT`]), read from its header alone.
pub fn file_format(path: &Path) -> Result<String, CheckpointError> {
    use std::io::Read;
    let (format, read) = (
        CheckpointError::format_at(path),
        CheckpointError::read_at(path),
    );
    let mut file = std::fs::File::open(path).map_err(read)?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(read)?;
    let len = u64::from_le_bytes(len);
    if len > MAX_HEADER_BYTES {
        return Err(format(format!(
            "a header of {len} bytes: not a safetensors file of this program"
        )));
    }
    let mut header = Vec::new();
    file.take(len).read_to_end(&mut header).map_err(read)?;
    let header: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| format(format!("its header: {e}")))?;
    header
        .get("__metadata__")
        .and_then(|m| m.get("format"))
        .and_then(serde_json::Value::as_str)
        .map(str::to_string)
        .ok_or_else(|| format("no format in its metadata: not a file of this program".into()))
}

/// Largest policy file read: a network of a billion parameters is not one of ours.
const MAX_POLICY_BYTES: u64 = 1 << 32;

/// Reads a policy file (`best.safetensors`: the tensors `0.weight`, `0.bias`, `2.weight`,
/// ... of PyTorch's `nn.Sequential`), its shape taken from the tensors themselves.
pub fn load_policy(path: &Path) -> Result<Policy, CheckpointError> {
    let (format, read) = (
        CheckpointError::format_at(path),
        CheckpointError::read_at(path),
    );
    let size = std::fs::metadata(path).map_err(read)?.len();
    if size > MAX_POLICY_BYTES {
        return Err(format(format!(
            "{size} bytes is more than a policy file of this program holds"
        )));
    }
    let bytes = std::fs::read(path).map_err(read)?;
    let (st, meta) = open_file(&bytes, POLICY_FORMAT).map_err(format)?;
    check_tensor_sums(&st, &meta).map_err(format)?;
    let mut sizes = Vec::new();
    let mut values = Vec::new();
    for k in (0..).step_by(2) {
        let Ok(w) = st.tensor(&format!("{k}.weight")) else {
            break;
        };
        let b = st
            .tensor(&format!("{k}.bias"))
            .map_err(|_| format(format!("tensor {k}.bias is missing")))?;
        let (&[out, inp], &[bias]) = (w.shape(), b.shape()) else {
            return Err(format(format!(
                "layer {k} is not a [out, in] weight and [out] bias"
            )));
        };
        if w.dtype() != Dtype::F32 || b.dtype() != Dtype::F32 || bias != out {
            return Err(format(format!("layer {k} is not f32 [out, in] and [out]")));
        }
        if sizes.last().is_some_and(|&prev| prev != inp) {
            return Err(format(format!(
                "layer {k} takes {inp} inputs, the layer before gives another number"
            )));
        }
        if sizes.is_empty() {
            sizes.push(inp);
        }
        sizes.push(out);
        values.push((
            le_values(w.data(), f32::from_le_bytes),
            le_values(b.data(), f32::from_le_bytes),
        ));
    }
    let (Some(&input), Some(&last)) = (sizes.first(), sizes.last()) else {
        return Err(format("no tensor 0.weight: not a policy".into()));
    };
    let (head, actions) = match meta.get("head").map(String::as_str) {
        None | Some("q") => (Head::Q, last),
        Some("dueling") => (Head::Dueling, last - 1),
        Some(other) => {
            return Err(format(format!(
                "head {other:?} is neither \"q\" nor \"dueling\""
            )));
        }
    };
    let shape = NetShape::with_head(input, &sizes[1..sizes.len() - 1], actions, head)
        .map_err(|e| format(e.to_string()))?;
    let mut params = vec![0.0f32; shape.num_params()];
    for (layer, (w, b)) in shape.layers().iter().zip(&values) {
        params[layer.weights()].copy_from_slice(w);
        params[layer.bias()].copy_from_slice(b);
    }
    let net = QNetwork::from_params(shape, params).map_err(|e| format(e.to_string()))?;
    Ok(Policy {
        net,
        env_step: meta.get("env_step").and_then(|v| v.parse().ok()),
        eval_mean_return: meta.get("eval_mean_return").and_then(|v| v.parse().ok()),
    })
}

/// Reads the checkpoint in run directory `dir` (or the file `dir` itself).
pub fn load(dir: &Path) -> Result<Checkpoint, CheckpointError> {
    let path = if dir.is_dir() {
        dir.join(FILE_NAME)
    } else {
        dir.to_path_buf()
    };
    let bytes = std::fs::read(&path).map_err(|source| CheckpointError::Read {
        path: path.clone(),
        source,
    })?;
    let format = |msg: String| CheckpointError::Format {
        path: path.clone(),
        msg,
    };
    let incompatible = |msg: String| CheckpointError::Incompatible {
        path: path.clone(),
        msg,
    };
    let (st, meta) = open_file(&bytes, FORMAT).map_err(format)?;
    let version = meta.get("format_version").cloned().unwrap_or_default();
    if version != FORMAT_VERSION.to_string() {
        return Err(incompatible(format!(
            "format version {version}, this build reads {FORMAT_VERSION}"
        )));
    }
    let state_text = meta
        .get("state")
        .ok_or_else(|| format("no state in the metadata".into()))?;
    if meta.get("state_crc32c") != Some(&checksum(state_text.as_bytes())) {
        return Err(format(
            "its state fails its checksum: the file is damaged".into(),
        ));
    }
    check_tensor_sums(&st, &meta).map_err(format)?;
    let state: CheckpointState =
        serde_json::from_str(state_text).map_err(|e| format(format!("state: {e}")))?;
    let cfg = &state.config;
    cfg.validate()
        .map_err(|e| incompatible(format!("its config: {e}")))?;
    let shape = cfg
        .hyper
        .net_shape()
        .map_err(|e| incompatible(e.to_string()))?;

    let tensor = |name: &str, dtype: Dtype, dims: &[usize]| -> Result<&[u8], CheckpointError> {
        let t = st
            .tensor(name)
            .map_err(|_| format(format!("tensor {name} is missing")))?;
        if t.dtype() != dtype || t.shape() != dims {
            return Err(incompatible(format!(
                "tensor {name} is {:?} {:?}, the stored config (hidden {:?}, {} replay) needs {dtype:?} {dims:?}",
                t.dtype(),
                t.shape(),
                cfg.hyper.hidden,
                cfg.hyper.replay.name()
            )));
        }
        Ok(t.data())
    };
    let net = |prefix: &str| -> Result<Vec<f32>, CheckpointError> {
        let mut params = vec![0.0f32; shape.num_params()];
        for (l, layer) in shape.layers().iter().enumerate() {
            let k = 2 * l;
            let w = tensor(
                &format!("{prefix}{k}.weight"),
                Dtype::F32,
                &[layer.fan_out, layer.fan_in],
            )?;
            params[layer.weights()].copy_from_slice(&le_values(w, f32::from_le_bytes));
            let b = tensor(&format!("{prefix}{k}.bias"), Dtype::F32, &[layer.fan_out])?;
            params[layer.bias()].copy_from_slice(&le_values(b, f32::from_le_bytes));
        }
        QNetwork::from_params(shape.clone(), params.clone())
            .map_err(|e| format(format!("{prefix}* network: {e}")))?;
        Ok(params)
    };
    let p = shape.num_params();
    let online = net("online.")?;
    let target = net("target.")?;
    let adam_m = le_values(tensor("adam.m", Dtype::F32, &[p])?, f32::from_le_bytes);
    let adam_v = le_values(tensor("adam.v", Dtype::F32, &[p])?, f32::from_le_bytes);
    for (name, values) in [("adam.m", &adam_m), ("adam.v", &adam_v)] {
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(format(format!(
                "tensor {name} holds a non-finite value at {i}"
            )));
        }
    }
    let replay = if state.replay_saved {
        let env = cfg.hyper.env.spec();
        let dim = env.obs_dim;
        let n = st
            .tensor("replay.action")
            .map_err(|_| format("tensor replay.action is missing".into()))?
            .shape()
            .first()
            .copied()
            .unwrap_or(0);
        let obs = le_values(
            tensor("replay.obs", Dtype::F32, &[n, dim])?,
            f32::from_le_bytes,
        );
        let next = le_values(
            tensor("replay.next_obs", Dtype::F32, &[n, dim])?,
            f32::from_le_bytes,
        );
        let action = le_values(
            tensor("replay.action", Dtype::U32, &[n])?,
            u32::from_le_bytes,
        );
        let reward = le_values(
            tensor("replay.reward", Dtype::F32, &[n])?,
            f32::from_le_bytes,
        );
        let term = tensor("replay.terminated", Dtype::U8, &[n])?;
        let trunc = tensor("replay.truncated", Dtype::U8, &[n])?;
        // Checkpoints written before n-step returns hold single steps only.
        let steps = match st.tensor("replay.steps") {
            Ok(_) => Some(le_values(
                tensor("replay.steps", Dtype::U16, &[n])?,
                u16::from_le_bytes,
            )),
            Err(_) => None,
        };
        let layout = RecordLayout::new(dim).map_err(|e| format(e.to_string()))?;
        let mut transitions = Records::with_capacity(layout, n);
        for i in 0..n {
            let head = Transition {
                action: action[i],
                reward: reward[i],
                terminated: term[i],
                truncated: trunc[i],
                steps: steps.as_ref().map_or(1, |s| s[i]),
                ..Transition::default()
            };
            let row = dim * i..dim * (i + 1);
            transitions.push_fields(&head, &obs[row.clone()], &next[row]);
        }
        if let Some(i) = transitions.iter().position(|t| !t.is_valid(&env)) {
            return Err(format(format!("replay transition {i} is invalid")));
        }
        let priorities = if cfg.hyper.replay == ReplayKind::Per {
            le_values(
                tensor("replay.priority", Dtype::F64, &[n])?,
                f64::from_le_bytes,
            )
        } else {
            Vec::new()
        };
        Some(ReplaySnapshot {
            transitions,
            next: state.replay_next,
            priorities,
            max_priority: state.replay_max_priority,
        })
    } else {
        None
    };
    Ok(Checkpoint {
        config: state.config,
        agent: AgentState {
            online,
            target,
            adam_m,
            adam_v,
            adam_steps: state.adam_steps,
            updates: state.updates,
            inserted: state.inserted,
            rng: state.replay_rng,
            replay,
        },
        recorder: state.recorder,
        engine: state.engine,
        updates_owed: state.updates_owed,
    })
}
