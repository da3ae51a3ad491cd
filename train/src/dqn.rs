//! DQN (Mnih et al. 2015) as paper §VI-C uses it (docs/training.md): an online and a target Q-network, a
//! Huber TD loss against `r + gamma (1 - terminated) max_a' Q_target(s', a')`, Adam, and a target copy
//! every `target_update` environment steps. Acting sees the sensors' exact frames (BEV bytes, f32
//! pseudo-image), as the runtime does; replayed frames enter as u8 (BEV pixels, quantised pseudo-image) and
//! become f32 in [0, 1] on the training device.

use tch::{Device, Kind, Tensor, nn};

use spikedrive_model::Model;

use crate::config::TrainConfig;
use crate::export::{ExportError, load_into};
use crate::nets::{NetSpec, QNet, Tape};
use crate::optim::{Adam, AdamConfig};
use crate::replay::Batch;

/// The learner: online and target networks on one device, and the optimiser.
#[derive(Debug)]
pub struct Dqn {
    /// Variables of the online network (named as the runtime's tensors).
    pub online_vs: nn::VarStore,
    /// The online network.
    pub online: QNet,
    /// Variables of the target network.
    pub target_vs: nn::VarStore,
    target: QNet,
    adam: Adam,
    gamma: f64,
    huber_delta: f64,
}

/// Frames as f32 in [0, 1], `[n, C, X, Y]`, on `device`: `pixels` holds n frames of u8 in the
/// sensors' [first][second] layout. Scaled as the runtime scales BEV bytes: `b as f32 * (1/255)`.
pub fn frames(pixels: &[u8], n: usize, shape: [i64; 3], device: Device) -> Tensor {
    Tensor::from_slice(pixels)
        .to_device(device)
        .reshape([n as i64, shape[0], shape[1], shape[2]])
        .to_kind(Kind::Float)
        * (1.0 / 255.0)
}

/// n pseudo-images (f32 in [0, 1]) as `[n, C, X, Y]` on `device`, values unchanged.
pub fn images(values: &[f32], n: usize, shape: [i64; 3], device: Device) -> Tensor {
    Tensor::from_slice(values)
        .to_device(device)
        .reshape([n as i64, shape[0], shape[1], shape[2]])
}

impl Dqn {
    /// Online and target networks holding the parameters of `init` (a model of `spec`'s variant and
    /// sizes, e.g. the runtime's seeded `Model::random_with_gain`).
    pub fn new(
        spec: NetSpec,
        init: &Model,
        device: Device,
        hp: &TrainConfig,
    ) -> Result<Dqn, ExportError> {
        keep_freed_memory();
        let mut online_vs = nn::VarStore::new(device);
        let online = QNet::new(&online_vs.root(), spec.clone());
        load_into(&mut online_vs, init)?;
        let mut target_vs = nn::VarStore::new(device);
        let target = QNet::new(&target_vs.root(), spec);
        target_vs.copy(&online_vs)?;
        target_vs.freeze();
        let clip_norm = (hp.grad_clip > 0.0).then_some(hp.grad_clip);
        let adam = Adam::new(
            &online_vs,
            AdamConfig {
                lr: hp.lr,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                clip_norm,
            },
        );
        Ok(Dqn {
            online_vs,
            online,
            target_vs,
            target,
            adam,
            gamma: hp.gamma,
            huber_delta: hp.huber_delta,
        })
    }

    /// The training device.
    pub fn device(&self) -> Device {
        self.online_vs.device()
    }

    /// Q-values `[n, actions]` of the online network for n frames (no gradient); `seeds` holds one
    /// rate-encoder seed per frame.
    pub fn q_values(&self, bev: &[u8], pseudo: &[f32], seeds: &[u64]) -> Tensor {
        let spec = self.online.spec();
        let (d, n) = (self.device(), seeds.len());
        tch::no_grad(|| {
            self.online.forward(
                &frames(bev, n, spec.bev_input, d),
                &images(pseudo, n, spec.lidar_input, d),
                seeds,
            )
        })
    }

    /// Greedy actions of the online network for `seeds.len()` frames.
    pub fn greedy(&self, bev: &[u8], pseudo: &[f32], seeds: &[u64]) -> Vec<i64> {
        Vec::<i64>::try_from(
            self.q_values(bev, pseudo, seeds)
                .argmax(-1, false)
                .to_device(Device::Cpu),
        )
        .expect("argmax gives int64")
    }

    /// One gradient step on `batch`; `seeds` holds the rate-encoder seeds of its frames s (first
    /// half) and s' (second half). Returns the Huber loss before the step.
    pub fn train_step(&mut self, batch: &Batch, seeds: &[u64]) -> f64 {
        let spec = self.online.spec().clone();
        let n = batch.actions.len();
        let (seeds_s, seeds_next) = seeds.split_at(n);
        let d = self.device();
        let s = (
            frames(&batch.bev, n, spec.bev_input, d),
            frames(&batch.pseudo, n, spec.lidar_input, d),
        );
        let s2 = (
            frames(&batch.next_bev, n, spec.bev_input, d),
            frames(&batch.next_pseudo, n, spec.lidar_input, d),
        );
        let actions = Tensor::from_slice(&batch.actions).to_device(d).unsqueeze(1);
        let rewards = Tensor::from_slice(&batch.rewards).to_device(d);
        let done = Tensor::from_slice(&batch.terminated).to_device(d);
        let target = tch::no_grad(|| {
            let next = self
                .target
                .forward(&s2.0, &s2.1, seeds_next)
                .max_dim(1, false)
                .0;
            rewards + (1.0 - done) * next * self.gamma
        });
        let tape = Tape::new();
        let q = self
            .online
            .forward_taped(&s.0, &s.1, seeds_s, &tape)
            .gather(1, &actions, false)
            .squeeze_dim(1);
        let loss = q.huber_loss(&target, tch::Reduction::Mean, self.huber_delta);
        tape.backward(&loss);
        self.adam.step(&self.online_vs);
        self.online.constrain();
        loss.double_value(&[])
    }

    /// Copies the online weights into the target network.
    pub fn sync_target(&mut self) {
        self.target_vs
            .copy(&self.online_vs)
            .expect("target and online networks have the same variables");
    }

    /// Gradient steps taken so far.
    pub fn gradient_steps(&self) -> i64 {
        self.adam.steps()
    }

    /// The optimiser (for checkpoints).
    pub fn adam_mut(&mut self) -> &mut Adam {
        &mut self.adam
    }

    /// The optimiser state (for checkpoints).
    pub fn adam(&self) -> &Adam {
        &self.adam
    }
}

/// Makes glibc keep freed memory for reuse instead of returning it to the kernel. By default every
/// freed block above the mmap threshold (128 KiB, adapting up to 32 MiB) is unmapped, so each
/// gradient step maps its large tensors afresh and the kernel zero-fills them page by page again
/// (about 15 % of a `fuzzy` step's samples at the `cpu` preset: docs/bench/train-throughput.txt).
/// With a fixed threshold of 32 MiB and up to 1 GiB of free heap kept, the next step reuses the
/// previous step's memory. Process-wide, and harmless to call more than once.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets glibc's allocator parameters (under the allocator's own lock);
    // it touches no memory of this program.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
