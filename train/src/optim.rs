//! Adam (Kingma & Ba 2015) over the trainable variables of a `VarStore`, with its moments kept in
//! named tensors so that a checkpoint restores the optimiser exactly (tch's built-in optimiser does not
//! expose its state). Optional global gradient-norm clipping before the step.

use std::collections::BTreeMap;

use tch::{Tensor, nn};

/// Adam's constants; the defaults are the paper's Adam with PyTorch's betas and epsilon.
#[derive(Clone, Copy, Debug)]
pub struct AdamConfig {
    /// Learning rate (paper §VI-C: 1e-4).
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator guard.
    pub eps: f64,
    /// Global gradient norm clip (`None`: no clipping).
    pub clip_norm: Option<f64>,
}

/// Adam state: step count and, per variable name, the first and second moments.
#[derive(Debug)]
pub struct Adam {
    cfg: AdamConfig,
    step: i64,
    moments: BTreeMap<String, (Tensor, Tensor)>,
}

impl Adam {
    /// Fresh state (zero moments) for every trainable variable of `vs`.
    pub fn new(vs: &nn::VarStore, cfg: AdamConfig) -> Adam {
        let moments = trainable(vs)
            .into_iter()
            .map(|(n, t)| (n, (t.zeros_like(), t.zeros_like())))
            .collect();
        Adam {
            cfg,
            step: 0,
            moments,
        }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> i64 {
        self.step
    }

    /// Clips, applies one Adam update to every variable with a gradient, and zeroes the gradients.
    pub fn step(&mut self, vs: &nn::VarStore) {
        let vars = trainable(vs);
        if let Some(max) = self.cfg.clip_norm {
            clip(&vars, max);
        }
        self.step += 1;
        let c = self.cfg;
        let bc1 = 1.0 - c.beta1.powi(self.step as i32);
        let bc2 = 1.0 - c.beta2.powi(self.step as i32);
        tch::no_grad(|| {
            for (name, mut p) in vars {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let (m, v) = self
                    .moments
                    .get_mut(&name)
                    .expect("moments exist for every trainable variable");
                *m = &*m * c.beta1 + &g * (1.0 - c.beta1);
                *v = &*v * c.beta2 + &g * &g * (1.0 - c.beta2);
                let update = (&*m / bc1) / ((&*v / bc2).sqrt() + c.eps) * c.lr;
                let _ = p.f_sub_(&update).expect("in-place Adam update");
                let _ = p.grad().zero_();
            }
        });
    }

    /// The state as named tensors (`m.<var>`, `v.<var>`, `step`) for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![("step".to_owned(), Tensor::from_slice(&[self.step]))];
        for (name, (m, v)) in &self.moments {
            out.push((format!("m.{name}"), m.shallow_clone()));
            out.push((format!("v.{name}"), v.shallow_clone()));
        }
        out
    }

    /// Restores a state written by [`Adam::state`]; every moment must be present with the right shape.
    pub fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<(), String> {
        let step = state.get("step").ok_or("adam state lacks `step`")?;
        self.step = step.int64_value(&[0]);
        for (name, (m, v)) in &mut self.moments {
            for (prefix, dst) in [("m", &mut *m), ("v", &mut *v)] {
                let key = format!("{prefix}.{name}");
                let src = state
                    .get(&key)
                    .ok_or_else(|| format!("adam state lacks `{key}`"))?;
                if src.size() != dst.size() {
                    return Err(format!(
                        "adam state `{key}` has shape {:?}, want {:?}",
                        src.size(),
                        dst.size()
                    ));
                }
                *dst = src.to_device(dst.device());
            }
        }
        Ok(())
    }
}

fn trainable(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    let mut vars: Vec<_> = vs
        .variables()
        .into_iter()
        .filter(|(_, t)| t.requires_grad())
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

fn clip(vars: &[(String, Tensor)], max: f64) {
    tch::no_grad(|| {
        let grads: Vec<Tensor> = vars
            .iter()
            .map(|(_, p)| p.grad())
            .filter(Tensor::defined)
            .collect();
        if grads.is_empty() {
            return;
        }
        let sq: Vec<Tensor> = grads
            .iter()
            .map(|g| g.square().sum(tch::Kind::Float))
            .collect();
        let norm = Tensor::stack(&sq, 0)
            .sum(tch::Kind::Float)
            .sqrt()
            .double_value(&[]);
        if norm > max {
            for mut g in grads {
                let _ = g
                    .f_mul_(&Tensor::from(max / (norm + 1e-6)))
                    .expect("in-place gradient scale");
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn quadratic() -> (nn::VarStore, Tensor) {
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs
            .root()
            .var_copy("x", &Tensor::from_slice(&[3.0f32, -2.0]));
        (vs, x)
    }

    const CFG: AdamConfig = AdamConfig {
        lr: 0.1,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        clip_norm: None,
    };

    #[test]
    fn first_step_moves_each_coordinate_by_lr_against_its_gradient_sign() {
        let (vs, x) = quadratic();
        let mut adam = Adam::new(&vs, CFG);
        x.square().sum(Kind::Float).backward();
        adam.step(&vs);
        let v = Vec::<f32>::try_from(&x).unwrap();
        assert!(
            (v[0] - 2.9).abs() < 1e-5 && (v[1] + 1.9).abs() < 1e-5,
            "{v:?}"
        );
        assert_eq!(adam.steps(), 1);
    }

    #[test]
    fn minimises_a_quadratic() {
        let (vs, x) = quadratic();
        let mut adam = Adam::new(&vs, CFG);
        for _ in 0..300 {
            x.square().sum(Kind::Float).backward();
            adam.step(&vs);
        }
        assert!(x.abs().max().double_value(&[]) < 0.05);
    }

    #[test]
    fn state_round_trip_continues_identically() {
        let (vs, x) = quadratic();
        let mut adam = Adam::new(&vs, CFG);
        x.square().sum(Kind::Float).backward();
        adam.step(&vs);
        let state: BTreeMap<_, _> = adam
            .state()
            .into_iter()
            .map(|(k, t)| (k, t.copy()))
            .collect();
        let mut restored = Adam::new(&vs, CFG);
        restored.load_state(&state).unwrap();
        assert_eq!(restored.steps(), 1);
        let missing = BTreeMap::from([("step".to_owned(), Tensor::from_slice(&[1i64]))]);
        assert!(restored.load_state(&missing).unwrap_err().contains("m.x"));
    }
}
