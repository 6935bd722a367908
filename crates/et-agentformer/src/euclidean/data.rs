//! AgentFormer's own loader (euclidean-baselines.md §4.1) and the pre-processing of its
//! `set_data` (§4.2).

use std::collections::{BTreeMap, HashMap};
use std::f64::consts::TAU;
use std::path::Path;

use et_data::ndarray::Array3;
use et_data::{Dataset, Row, Split};
use rand::{Rng, RngCore};
use tch::{Device, Tensor};

use super::config::{EuclideanConfig, SceneOrigin};
use super::{Error, FUTURE_FRAMES, PAST_FRAMES, Result};

/// One AgentFormer sample: a recording at its current frame t, with the agents present at every
/// frame t − 7 … t + 12. Positions are in the file's unit (metres; pixels on SDD and GCS), as
/// metrics read them (÷ `traj_scale` happens in [`prepare`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The recording's file stem, e.g. `biwi_eth`.
    pub sequence: String,
    /// The current (last observed) frame t, in AgentFormer's numbering (frame id / frame step).
    pub frame: i64,
    /// Agent ids, in the order of their rows at frame t.
    pub agents: Vec<f64>,
    /// Positions at frames t − 7 … t.
    ///
    /// # Shapes
    /// `(N, 8, 2)`
    pub past: Array3<f64>,
    /// Positions at frames t + 1 … t + 12.
    ///
    /// # Shapes
    /// `(N, 12, 2)`
    pub future: Array3<f64>,
}

impl Sample {
    /// Agents of the sample.
    pub fn num_agents(&self) -> usize {
        self.agents.len()
    }
}

/// Every sample of one recording, in frame order: for each frame t (stride 1) whose window
/// t − 7 … t + 12 lies inside the recording, the agents of frame t found at every frame of the
/// window by exact frame number (no gap bridging; one agent suffices). Frames without such an
/// agent give no sample. AgentFormer's frame t is the frame id divided by `frame_step`
/// ([`Dataset::frame_step`]: `convert_ethucy.py` divides ETH/UCY's by 10). Rows whose frame id is
/// not a multiple of it can never be found, as in the original's exact comparison (the committed
/// data have none). A second row of an agent in one frame is ignored.
pub fn samples_from_rows(rows: &[Row], sequence: &str, frame_step: f64) -> Vec<Sample> {
    let mut frames: BTreeMap<i64, Vec<(f64, [f64; 2])>> = BTreeMap::new();
    for row in rows {
        let frame = row.frame / frame_step;
        if frame.fract() == 0.0 {
            frames.entry(frame as i64).or_default().push((row.ped, [row.x, row.y]));
        }
    }
    let lookup: HashMap<i64, HashMap<u64, [f64; 2]>> = frames
        .iter()
        .map(|(&frame, agents)| {
            let mut by_id = HashMap::new();
            for &(ped, position) in agents {
                by_id.entry(ped.to_bits()).or_insert(position);
            }
            (frame, by_id)
        })
        .collect();
    let (Some(&first), Some(&last)) = (frames.keys().next(), frames.keys().next_back()) else {
        return Vec::new();
    };
    let window = |t: i64| (t - PAST_FRAMES + 1)..=(t + FUTURE_FRAMES);
    let mut samples = Vec::new();
    for t in (first + PAST_FRAMES - 1)..=(last - FUTURE_FRAMES) {
        let Some(current) = frames.get(&t) else { continue };
        let mut agents: Vec<f64> = Vec::new();
        let mut tracks: Vec<Vec<[f64; 2]>> = Vec::new();
        for &(ped, _) in current {
            if agents.contains(&ped) {
                continue;
            }
            let track: Option<Vec<[f64; 2]>> =
                window(t).map(|f| lookup.get(&f).and_then(|by_id| by_id.get(&ped.to_bits())).copied()).collect();
            if let Some(track) = track {
                agents.push(ped);
                tracks.push(track);
            }
        }
        if agents.is_empty() {
            continue;
        }
        let steps = |range: std::ops::Range<usize>| {
            let len = range.len();
            Array3::from_shape_fn((agents.len(), len, 2), |(i, j, c)| tracks[i][range.start + j][c])
        };
        let past_len = PAST_FRAMES as usize;
        samples.push(Sample {
            sequence: sequence.into(),
            frame: t,
            past: steps(0..past_len),
            future: steps(past_len..past_len + FUTURE_FRAMES as usize),
            agents,
        });
    }
    samples
}

/// Every sample of a split: each recording of [`Dataset::recordings`] (ETH/UCY: the
/// Social-GAN files `convert_ethucy.py` reads, test = the held-out recordings, train / val = the
/// others' `*_train` / `*_val`, in sorted name order; SDD and GCS: the recordings our other
/// models' windows are cut from, in pixels) through [`samples_from_rows`].
///
/// # Errors
/// [`Error::Data`] when a file cannot be read or is malformed.
pub fn load_samples(data_root: &Path, dataset: Dataset, split: Split) -> Result<Vec<Sample>> {
    let mut samples = Vec::new();
    for recording in dataset.recordings(data_root, split)? {
        let sequence = recording.path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        samples.extend(samples_from_rows(&recording.rows, &sequence, dataset.frame_step()));
    }
    Ok(samples)
}

/// A sample as the model reads it (§4.2): positions ÷ `traj_scale`, relative to the scene
/// origin `o` ("scene-norm"), time-major as the original's tensors, float32.
#[derive(Debug)]
pub struct SceneInput {
    /// `[p − o; v]` of the past, the context encoder's tokens.
    ///
    /// # Shapes
    /// `(8, N, 4)`
    pub past: Tensor,
    /// `[p − o; v]` of the future, the future encoder's tokens.
    ///
    /// # Shapes
    /// `(12, N, 4)`
    pub future: Tensor,
    /// The future `p − o`: the losses' target.
    ///
    /// # Shapes
    /// `(12, N, 2)`
    pub future_norm: Tensor,
    /// The last observed `p − o`: the decoder's first input and the base of its outputs.
    ///
    /// # Shapes
    /// `(N, 2)`
    pub last: Tensor,
    /// The scene origin `o`, in metres ÷ `traj_scale`.
    ///
    /// # Shapes
    /// `(2)`
    pub origin: Tensor,
    /// The scale the positions were divided by.
    pub traj_scale: f64,
}

impl SceneInput {
    /// Agents of the scene.
    pub fn num_agents(&self) -> i64 {
        self.last.size()[0]
    }

    /// The same input on `device`.
    pub fn to_device(&self, device: Device) -> Self {
        Self {
            past: self.past.to_device(device),
            future: self.future.to_device(device),
            future_norm: self.future_norm.to_device(device),
            last: self.last.to_device(device),
            origin: self.origin.to_device(device),
            traj_scale: self.traj_scale,
        }
    }

    /// Scene-norm decoder outputs as absolute positions in metres: `(x + o)·traj_scale`.
    ///
    /// # Shapes
    /// `norm`: `(S, 12, N, 2)` → `(S, N, 12, 2)`.
    pub fn to_metres(&self, norm: &Tensor) -> Tensor {
        ((norm + &self.origin) * self.traj_scale).permute([0, 2, 1, 3])
    }

    /// The ground-truth future in metres (equal to the sample's, to float32 precision, for an
    /// input prepared without augmentation).
    ///
    /// # Shapes
    /// → `(N, 12, 2)`.
    pub fn future_metres(&self) -> Tensor {
        self.to_metres(&self.future_norm.unsqueeze(0)).squeeze_dim(0)
    }
}

/// AgentFormer's `set_data` (§4.2), in this order:
/// 1. positions ÷ `traj_scale`; the scene origin `o` from past positions only (the "†" fix,
///    §4.6): the mean of all agents' past positions, or for zara1 (its config omits
///    `scene_orig_all_past`) of their current positions;
/// 2. with `augment` (training only): the whole scene rotated about `o` by θ ~ U(0, 2π);
/// 3. with `augment`, when there are more than `max_train_agent` agents: that many drawn
///    uniformly **with replacement** (an agent may appear twice, as with `np.random.choice`);
/// 4. the derived inputs: `p − o` and velocities `v_t = p_t − p_{t−1}`, the first past velocity
///    a copy of the second, the first future one `p_{t+1} − p_t`.
///
/// `augment = None` is evaluation, and DLow training (its frozen VAE is in eval mode: no
/// rotation, no agent cap). The only random draws come from `augment`.
///
/// # Shapes
/// `sample.past`: `(N, 8, 2)`, `sample.future`: `(N, 12, 2)`, N ≥ 1.
///
/// # Errors
/// [`Error::Shape`] when the sample's arrays do not have those shapes.
pub fn prepare(sample: &Sample, config: &EuclideanConfig, augment: Option<&mut dyn RngCore>) -> Result<SceneInput> {
    let n = sample.num_agents();
    let (past_len, future_len) = (PAST_FRAMES as usize, FUTURE_FRAMES as usize);
    for (what, array, len) in [("sample.past", &sample.past, past_len), ("sample.future", &sample.future, future_len)] {
        if n == 0 || array.shape() != [n, len, 2] {
            return Err(Error::Shape {
                what,
                got: array.shape().iter().map(|&d| d as i64).collect(),
                expected: format!("[N, {len}, 2] with N = {n} ≥ 1 agents"),
            });
        }
    }
    let steps = past_len + future_len;
    let scale = config.traj_scale;
    // tracks[i][t]: agent i at window step t (0..8 past, 8..20 future), ÷ traj_scale.
    let mut tracks: Vec<Vec<[f64; 2]>> = (0..n)
        .map(|i| {
            (0..steps)
                .map(|t| {
                    let (array, j) = if t < past_len { (&sample.past, t) } else { (&sample.future, t - past_len) };
                    [array[[i, j, 0]] / scale, array[[i, j, 1]] / scale]
                })
                .collect()
        })
        .collect();
    let origin_steps = match config.origin {
        SceneOrigin::AllPast => 0..past_len,
        SceneOrigin::Current => past_len - 1..past_len,
    };
    let count = (n * origin_steps.len()) as f64;
    let mut origin = [0.0; 2];
    for track in &tracks {
        for p in &track[origin_steps.clone()] {
            origin[0] += p[0] / count;
            origin[1] += p[1] / count;
        }
    }
    if let Some(rng) = augment {
        let theta = rng.gen_range(0.0..TAU);
        let (sin, cos) = theta.sin_cos();
        for p in tracks.iter_mut().flatten() {
            let (dx, dy) = (p[0] - origin[0], p[1] - origin[1]);
            *p = [origin[0] + dx * cos - dy * sin, origin[1] + dx * sin + dy * cos];
        }
        if n > config.max_train_agent {
            tracks = (0..config.max_train_agent).map(|_| tracks[rng.gen_range(0..n)].clone()).collect();
        }
    }
    let n = tracks.len();
    // Time-major buffers: [p − o; v] per (t, agent), and p − o alone for the target.
    let mut features = vec![0f32; steps * n * 4];
    for (i, track) in tracks.iter().enumerate() {
        for t in 0..steps {
            // The first past velocity copies the second; the first future one is p_{t+1} − p_t.
            let from = if t == 0 { 1 } else { t };
            let velocity = [track[from][0] - track[from - 1][0], track[from][1] - track[from - 1][1]];
            let at = (t * n + i) * 4;
            let values = [track[t][0] - origin[0], track[t][1] - origin[1], velocity[0], velocity[1]];
            for (slot, value) in features[at..at + 4].iter_mut().zip(values) {
                *slot = value as f32;
            }
        }
    }
    let all = Tensor::from_slice(&features).view([steps as i64, n as i64, 4]);
    let past = all.narrow(0, 0, PAST_FRAMES);
    let future = all.narrow(0, PAST_FRAMES, FUTURE_FRAMES);
    Ok(SceneInput {
        last: past.get(PAST_FRAMES - 1).narrow(1, 0, 2).contiguous(),
        future_norm: future.narrow(2, 0, 2).contiguous(),
        past: past.contiguous(),
        future: future.contiguous(),
        origin: Tensor::from_slice(&[origin[0] as f32, origin[1] as f32]),
        traj_scale: scale,
    })
}
