//! After warm-up, [`Engine::infer`] performs no heap allocation: a counting global allocator
//! watches a run of frames of every variant (this test binary has no other tests, so nothing else
//! allocates meanwhile).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use spikedrive_engine::{Engine, FrameInput};
use spikedrive_model::{Granularity, Model, Preset, Variant};

/// The system allocator, counting allocations and reallocations.
struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every method forwards to `System` unchanged (counting is a side effect), so this
// allocator upholds `GlobalAlloc`'s contract exactly as `System` does.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn infer_does_not_allocate_after_warm_up() {
    let mut preset = Preset::by_name("tiny").unwrap();
    preset.spiking.attention_scale = 1.0;
    let f32_models = Variant::ALL.map(|v| Model::random_with_gain(v, &preset, 5, 4.0).unwrap());
    // The integer engine of a quantized model too (Variant::ALL[2] is fuzzy).
    let int8 = f32_models[2].quantize(8, Granularity::Channel).unwrap();
    for model in f32_models.iter().chain([&int8]) {
        let variant = model.variant();
        let mut engine = Engine::new(model).unwrap();
        let (nb, np) = engine.input_lens();
        let frames: Vec<(Vec<u8>, Vec<f32>)> = (0..4u32)
            .map(|k| {
                let bev = (0..nb as u32)
                    .map(|i| (i.wrapping_mul(37 + k) % 256) as u8)
                    .collect();
                let pseudo = (0..np as u32)
                    .map(|i| (i.wrapping_mul(11 + k) % 101) as f32 / 100.0)
                    .collect();
                (bev, pseudo)
            })
            .collect();
        let (bev, pseudo) = &frames[0];
        engine
            .infer(&FrameInput {
                bev,
                pseudo,
                seed: 0,
            })
            .unwrap();
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        let mut spikes = 0;
        for (seed, (bev, pseudo)) in frames.iter().enumerate() {
            spikes += engine
                .infer(&FrameInput {
                    bev,
                    pseudo,
                    seed: seed as u64,
                })
                .unwrap()
                .total
                .spikes;
        }
        assert_eq!(
            ALLOCATIONS.load(Ordering::SeqCst) - before,
            0,
            "{variant} allocated per frame"
        );
        assert!(
            variant == Variant::Ann || spikes > 0,
            "{variant}: frames too weak to exercise the engine"
        );
    }
}
