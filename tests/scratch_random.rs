use lunar_lab::env::{Action, Config, LunarLander};
use lunar_lab::rng::Rng;
#[test]
#[ignore]
fn dump_random_flights() {
    let mut env = LunarLander::new(Config::default()).unwrap();
    let first: u64 = std::env::var("FIRST").map(|s| s.parse().unwrap()).unwrap_or(0);
    let n: u64 = std::env::var("N").map(|s| s.parse().unwrap()).unwrap_or(300);
    let mut out = String::new();
    for seed in first..first + n {
        env.reset(seed);
        let mut rng = Rng::new(1_000_000 + seed);
        let mut ret = 0.0f64;
        let mut first_leg = 0;
        loop {
            let a = (rng.next_u64() >> 62) as u8;
            let step = env.step(Action::Discrete(a));
            ret += step.reward as f64;
            if first_leg == 0 && (step.obs[6] > 0.5 || step.obs[7] > 0.5) { first_leg = env.episode_steps(); }
            if step.terminated || step.truncated {
                out += &format!("{seed} {} {ret:.3} {:?} {first_leg}\n", env.episode_steps(), step.outcome.unwrap());
                break;
            }
        }
    }
    std::fs::write("/tmp/random_here.txt", out).unwrap();
}
#[test]
#[ignore]
fn trace_random_flight() {
    let mut env = LunarLander::new(Config::default()).unwrap();
    let seed: u64 = std::env::var("SEED").unwrap().parse().unwrap();
    env.reset(seed);
    let mut rng = Rng::new(1_000_000 + seed);
    let mut out = String::new();
    loop {
        let a = (rng.next_u64() >> 62) as u8;
        let step = env.step(Action::Discrete(a));
        let (h, _) = env.hull_state();
        let j = env.leg_joint_angles();
        out += &format!("{} a{} x{:.4} y{:.4} ang{:.4} vx{:.3} vy{:.3} w{:.3} j{:.3},{:.3} legs{}{}\n", env.episode_steps(), a, h.position[0], h.position[1], h.angle, h.linvel[0], h.linvel[1], h.angvel, j[0], j[1], step.obs[6], step.obs[7]);
        if step.terminated || step.truncated { break; }
    }
    std::fs::write("/tmp/trace_here.txt", out).unwrap();
}
#[test]
#[ignore]
fn dump_resets() {
    let mut env = LunarLander::new(Config::default()).unwrap();
    for seed in 0..5 {
        env.reset(seed);
        let (h, _) = env.hull_state();
        let (s, c) = h.angle.sin_cos();
        let com = [h.position[0] - s * 0.10130719, h.position[1] + c * 0.10130719];
        println!("{seed} pos {:?} ang {} v {:?} w {} wc {:?}", h.position, h.angle, h.linvel, h.angvel, com);
    }
}
#[test]
#[ignore]
fn engine_kicks() {
    let mut env = LunarLander::new(Config::default()).unwrap();
    for a in [0u8, 1, 2, 3] {
        let mut sum = [0.0f64; 3];
        for seed in 0..20 {
            env.reset(seed);
            env.set_hull_state_for_test([10.0, 11.0], 0.0, [0.0, 0.0], 0.0);
            env.step(Action::Discrete(0));
            let (h0, _) = env.hull_state();
            env.step(Action::Discrete(a));
            let (h1, _) = env.hull_state();
            sum[0] += (h1.linvel[0] - h0.linvel[0]) as f64; sum[1] += (h1.linvel[1] - h0.linvel[1]) as f64; sum[2] += (h1.angvel - h0.angvel) as f64;
        }
        println!("action {a}: dvx {:.4} dvy {:.4} dw {:.4}", sum[0] / 20.0, sum[1] / 20.0, sum[2] / 20.0);
    }
}
