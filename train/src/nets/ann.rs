//! Forward pass of the `ann` baseline (MM-DQN): analog pixels, ReLU convolutions, token embedding with
//! a learnable positional term, one pre-norm cross-attention block (queries from the pseudo-image
//! tokens, keys/values from the BEV tokens, softmax over keys with scale 1/sqrt(head width)), a GELU
//! feed-forward block, both with residuals, and a ReLU head:
//! ```text
//! E1 = W_e1 tokens(S1) + P1,  E2 = W_e2 tokens(S2) + P2
//! Q = W_q LN_q(E2), K = W_k LN_kv(E1), V = W_v LN_kv(E1)
//! R = E2 + W_o concat_h(softmax(Q_h K_h^T / sqrt(d_h)) V_h)
//! F = R + W_2 GELU(W_1 LN_ffn(R))          GELU in its tanh form, as the engine computes it
//! Q-values = W_out ReLU(W_h flatten(F))
//! ```

use tch::Tensor;
use tch::nn::Module;

use super::{QNet, Trunk, to_tokens};

/// Q-values `[B, actions]` for frames in [0, 1] (`bev`, `pseudo`: `[B, C, X, Y]` f32).
pub fn forward(net: &QNet, bev: &Tensor, pseudo: &Tensor) -> Tensor {
    let [norm_q, norm_kv, norm_ffn] = net
        .norms
        .as_ref()
        .expect("the ann variant registers norm.*");
    let e1 = trunk(&net.bev, bev);
    let e2 = trunk(&net.lidar, pseudo);
    let kv = norm_kv.forward(&e1);
    let h = net.spec.heads;
    let q = split(&net.q.forward(&norm_q.forward(&e2)), h);
    let k = split(&net.k.forward(&kv), h);
    let v = split(&net.v.forward(&kv), h);
    let scale = 1.0 / ((net.spec.embed / h) as f64).sqrt();
    let att = (q.matmul(&k.transpose(-1, -2)) * scale).softmax(-1, tch::Kind::Float);
    let r = &e2 + net.o.forward(&merge(&att.matmul(&v)));
    let f = &r
        + net
            .ffn2
            .forward(&net.ffn1.forward(&norm_ffn.forward(&r)).gelu("tanh"));
    net.head_out
        .forward(&net.head_hidden.forward(&f.flatten(1, 2)).relu())
}

fn trunk(t: &Trunk, x: &Tensor) -> Tensor {
    let s = t
        .convs
        .iter()
        .fold(x.shallow_clone(), |s, c| c.forward(&s).relu());
    t.embed.forward(&to_tokens(&s)) + &t.pos
}

/// `[B, L, E]` to `[B, H, L, E/H]`.
fn split(x: &Tensor, h: i64) -> Tensor {
    let s = x.size();
    x.reshape([s[0], s[1], h, s[2] / h]).transpose(1, 2)
}

/// `[B, H, L, E/H]` back to `[B, L, E]`.
fn merge(x: &Tensor) -> Tensor {
    let s = x.size();
    x.transpose(1, 2).reshape([s[0], s[2], s[1] * s[3]])
}
