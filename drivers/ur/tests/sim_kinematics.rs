//! The simulator's `actual_TCP_pose`, read over RTDE, against `kinematics::forward` of the
//! `actual_q` in the same package, on seeded random joints, with and without a TCP offset,
//! for an e-Series and a CB3 model.

mod common;

use std::time::Duration;

use common::{eventually, sim_with};
use pickcell_ur::kinematics::{DhParams, forward, isometry_to_pose_vector, pose_vector_to_isometry};
use pickcell_ur::rtde::{ControllerVersion, RtdeClient, RtdeClientConfig};
use pickcell_ur::sim::SimConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

async fn check(dh: DhParams, version: ControllerVersion, seed: u64) {
    let mut cfg = SimConfig::default().running();
    cfg.dh = dh;
    cfg.version = version;
    let sim = sim_with(cfg).await;
    let mut rtde_cfg = RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        vec!["actual_q".into(), "actual_TCP_pose".into(), "tcp_offset".into()],
        vec![],
    );
    rtde_cfg.stale_periods = 1000;
    let client = RtdeClient::connect(rtde_cfg).await.expect("connects");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for trial in 0..20 {
        let q: [f64; 6] = std::array::from_fn(|_| rng.random_range(-3.0..3.0));
        let offset = if trial % 2 == 0 {
            [0.0; 6]
        } else {
            [
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                rng.random_range(0.0..0.2),
                0.3,
                -0.2,
                0.1,
            ]
        };
        sim.with_state(|s| {
            s.q = q;
            s.tcp_offset = offset;
        });
        assert!(
            eventually(Duration::from_secs(2), || client
                .latest()
                .and_then(|d| d.vector6d("actual_q"))
                == Some(q))
            .await,
            "the new joints reach the stream"
        );
        let d = client.latest().expect("data");
        assert_eq!(d.vector6d("tcp_offset"), Some(offset));
        let reported = d.vector6d("actual_TCP_pose").expect("pose");
        let expected = forward(&dh, &q) * pose_vector_to_isometry(&offset);
        let got = pose_vector_to_isometry(&reported);
        let dt = (got.translation.vector - expected.translation.vector).norm();
        let dr = got.rotation.angle_to(&expected.rotation);
        assert!(dt < 1e-9 && dr < 1e-9, "trial {trial}: {dt:e} m, {dr:e} rad");
        assert_eq!(
            reported,
            isometry_to_pose_vector(&expected),
            "bit-identical: the same FK"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_pose_is_fk_of_the_joints_ur5e() {
    check(
        DhParams::UR5E,
        ControllerVersion {
            major: 5,
            minor: 11,
            bugfix: 1,
            build: 1,
        },
        11,
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_pose_is_fk_of_the_joints_ur10_cb3() {
    check(
        DhParams::UR10,
        ControllerVersion {
            major: 3,
            minor: 15,
            bugfix: 7,
            build: 1,
        },
        12,
    )
    .await;
}
