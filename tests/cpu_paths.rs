//! The shader's path scheme (two rolling rows and 2-bit directions, `directions_path`)
//! against the full-matrix backtrack it replaces: a hand-worked tie, then seeded random
//! pairs with many exact ties, bands and degenerate one-frame shapes.
use fmgpu::cpu::dtw_path::{backtrack, cost_matrix, directions_path};
use fmgpu::engine::{DtwOptions, FrameCost};
use fmgpu::rng::Rng;

fn reference(q: &[f32], r: &[f32], dim: usize, opts: &DtwOptions) -> (Vec<(u32, u32)>, f32) {
    let (n, m) = (q.len() / dim, r.len() / dim);
    let acc = cost_matrix(q, r, dim, opts);
    (backtrack(&acc, n, m), acc[n * m - 1])
}

#[test]
fn hand_worked_tie_takes_the_diagonal() {
    // q = [0, 1, 2], r = [0, 2]: costs (q_i − r_j)² are [[0, 4], [1, 1], [4, 0]], so the
    // accumulated matrix is [[0, 4], [1, 1], [5, 1]]. From (2, 1) the diagonal (1, 0) and
    // (1, 1) both hold 1; the diagonal wins, then (1, 0) can only go up.
    let (path, cost) = directions_path(&[0.0, 1.0, 2.0], &[0.0, 2.0], 1, &DtwOptions::new());
    assert_eq!(path, vec![(0, 0), (1, 0), (2, 1)]);
    assert_eq!(cost, 1.0);
}

#[test]
fn directions_match_the_full_matrix_backtrack() {
    for seed in 0..40u64 {
        let mut rng = Rng::new(seed);
        let dim = [1, 4, 7][seed as usize % 3];
        // Values on a coarse grid make many accumulated costs exactly equal.
        let mut frames = |len: usize| -> Vec<f32> {
            (0..len * dim)
                .map(|_| rng.below(3) as f32 - 1.0)
                .collect::<Vec<f32>>()
        };
        let (n, m) = match seed % 5 {
            0 => (1, 1 + seed as usize * 3),
            1 => (1 + seed as usize * 3, 1),
            _ => (1 + (seed as usize * 37) % 90, 1 + (seed as usize * 53) % 90),
        };
        let (q, r) = (frames(n), frames(m));
        for opts in [
            DtwOptions::new(),
            DtwOptions::new().cost(FrameCost::Quaternion),
            DtwOptions::new().band(seed as u32 % 4),
        ] {
            let (path, cost) = directions_path(&q, &r, dim, &opts);
            let (want_path, want_cost) = reference(&q, &r, dim, &opts);
            assert_eq!(path, want_path, "seed {seed} {n} × {m} {opts:?}");
            assert_eq!(
                cost.to_bits(),
                want_cost.to_bits(),
                "seed {seed} {n} × {m} {opts:?}"
            );
        }
    }
}
