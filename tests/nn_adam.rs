//! Adam against the update rule computed by hand, and an exact checkpoint round trip.

use sbppo::nn::{Adam, AdamConfig};

#[test]
fn adam_defaults_are_spec() {
    let c = AdamConfig::default();
    assert_eq!((c.lr, c.beta1, c.beta2, c.eps), (5e-4, 0.9, 0.999, 1e-5));
}

#[test]
fn adam_matches_hand_computation() {
    // Two parameters, three steps with gradients (1, -2), (0.5, 0), (-1, 3), lr 0.1,
    // betas 0.9 / 0.999, eps 1e-8. Values computed by hand from the rule
    // m_t = b1 m + (1-b1) g, v_t = b2 v + (1-b2) g^2,
    // p -= lr / (1 - b1^t) * m_t / (sqrt(v_t) / sqrt(1 - b2^t) + eps); tolerance 1e-12.
    let cfg = AdamConfig {
        lr: 0.1,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
    };
    let mut opt = Adam::<f64>::new(2, cfg);
    let mut p = vec![1.0, -1.0];
    let gs = [[1.0, -2.0], [0.5, 0.0], [-1.0, 3.0]];
    // Step 1: m = (0.1, -0.2), v = (0.001, 0.004); m_hat = g, v_hat = g^2, so the step is
    // lr * g / (|g| + eps): p = (1 - 0.1 / (1 + 1e-8), -1 + 0.1 * 2 / (2 + 1e-8)).
    opt.step(&mut p, &gs[0]);
    let hand1 = [1.0 - 0.1 / (1.0 + 1e-8), -1.0 + 0.1 * 2.0 / (2.0 + 1e-8)];
    assert!(
        (p[0] - hand1[0]).abs() < 1e-12 && (p[1] - hand1[1]).abs() < 1e-12,
        "{p:?}"
    );
    // Step 2: m = (0.9*0.1 + 0.05, 0.9*(-0.2)) = (0.14, -0.18);
    // v = (0.999*0.001 + 0.001*0.25, 0.999*0.004) = (0.001249, 0.003996);
    // bc1 = 0.19, bc2 = 0.001999.
    let m2 = [0.14, -0.18];
    let v2: [f64; 2] = [0.001249, 0.003996];
    let (bc1, bc2) = (1.0 - 0.9f64.powi(2), 1.0 - 0.999f64.powi(2));
    let hand2: Vec<f64> = (0..2)
        .map(|i| hand1[i] - 0.1 / bc1 * m2[i] / (v2[i].sqrt() / bc2.sqrt() + 1e-8))
        .collect();
    opt.step(&mut p, &gs[1]);
    for i in 0..2 {
        assert!(
            (p[i] - hand2[i]).abs() < 1e-12,
            "step 2, param {i}: {} vs {}",
            p[i],
            hand2[i]
        );
        assert!((opt.m[i] - m2[i]).abs() < 1e-15 && (opt.v[i] - v2[i]).abs() < 1e-15);
    }
    // Step 3.
    let m3: [f64; 2] = [0.9 * 0.14 - 0.1, 0.9 * -0.18 + 0.3];
    let v3: [f64; 2] = [0.999 * 0.001249 + 0.001, 0.999 * 0.003996 + 0.009];
    let (bc1, bc2) = (1.0 - 0.9f64.powi(3), 1.0 - 0.999f64.powi(3));
    let hand3: Vec<f64> = (0..2)
        .map(|i| hand2[i] - 0.1 / bc1 * m3[i] / (v3[i].sqrt() / bc2.sqrt() + 1e-8))
        .collect();
    opt.step(&mut p, &gs[2]);
    for i in 0..2 {
        assert!(
            (p[i] - hand3[i]).abs() < 1e-12,
            "step 3, param {i}: {} vs {}",
            p[i],
            hand3[i]
        );
    }
    assert_eq!(opt.t, 3);
}

#[test]
fn adam_state_round_trips_exactly_through_bincode() {
    // Resume after 5 steps from the serialised state: 5 more steps give the same bits as an
    // uninterrupted run of 10.
    let n = 50;
    let grad = |k: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 7 + k * 3) % 11) as f32 / 11.0 - 0.5)
            .collect()
    };
    let mut a = Adam::<f32>::new(n, AdamConfig::default());
    let mut pa: Vec<f32> = (0..n).map(|i| i as f32 * 0.01).collect();
    for k in 0..5 {
        a.step(&mut pa, &grad(k));
    }
    let cfg = bincode::config::standard();
    let bytes = bincode::serde::encode_to_vec((&a, &pa), cfg).unwrap();
    let ((mut b, mut pb), used): ((Adam<f32>, Vec<f32>), usize) =
        bincode::serde::decode_from_slice(&bytes, cfg).unwrap();
    assert_eq!(used, bytes.len());
    assert_eq!(b, a);
    for k in 5..10 {
        a.step(&mut pa, &grad(k));
        b.step(&mut pb, &grad(k));
    }
    assert_eq!(
        pa.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        pb.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    assert_eq!(a, b);
}
