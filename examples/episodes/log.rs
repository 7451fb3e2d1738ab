//! The pendulum's episode logs (the training log as a LeRobot data set, `lerobot/`, and
//! as `log.npz`; `test.npz` for the test set) and the faulty analytic model's one-step
//! change of state, as a registered base.

use candle_core::{Device, Module, Tensor};
use lab::pendulum::system::{DT, Pendulum, U_MAX};
use std::path::{Path, PathBuf};
use suffice::prelude::*;

/// Where the logs go (the spec names them relative to itself).
pub fn folder() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("target/suffice/episodes")
}

/// `episodes` episodes of `steps` steps of the real pendulum under a random torque that
/// changes slowly, from random states, as arrays: `episode_index`, `frame_index`
/// (int64), `observation.state` (T, 2: θ, ω), `action` (T, 1), `next.done` (uint8).
pub fn episodes(episodes: usize, steps: usize, seed: u64) -> Result<Vec<(String, Tensor)>> {
    let real = Pendulum::real();
    let mut rng = Rng::seed_from(seed);
    let (mut ep, mut frame, mut state, mut action, mut done) =
        (vec![], vec![], vec![], vec![], vec![]);
    for e in 0..episodes {
        let mut s = [rng.uniform(-3.0, 3.0), rng.uniform(-2.0, 2.0)];
        let mut u = 0.0;
        for k in 0..steps {
            u = (0.8 * u + 0.2 * rng.uniform(-U_MAX, U_MAX)).clamp(-U_MAX, U_MAX);
            ep.push(e as i64);
            frame.push(k as i64);
            state.extend([s[0] as f32, s[1] as f32]);
            action.push(u as f32);
            done.push(u8::from(k + 1 == steps));
            s = real.step(s, u);
        }
    }
    let (n, dev) = (ep.len(), Device::Cpu);
    Ok(vec![
        ("episode_index".into(), Tensor::from_vec(ep, n, &dev)?),
        ("frame_index".into(), Tensor::from_vec(frame, n, &dev)?),
        (
            "observation.state".into(),
            Tensor::from_vec(state, (n, 2), &dev)?,
        ),
        ("action".into(), Tensor::from_vec(action, (n, 1), &dev)?),
        ("next.done".into(), Tensor::from_vec(done, n, &dev)?),
    ])
}

/// Writes `log.npz` (400 episodes of 50 steps), the same episodes as the LeRobot data
/// set `lerobot/`, and `test.npz` (100, another seed).
pub fn write_logs(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    for (file, n, seed) in [("log.npz", 400, 1), ("test.npz", 100, 2)] {
        let tmp = dir.join(format!(".{file}.tmp"));
        let arrays = episodes(n, 50, seed)?;
        Tensor::write_npz(&arrays, &tmp)?;
        std::fs::rename(&tmp, dir.join(file)).map_err(|e| Error::io(dir, e))?;
        if file == "log.npz" {
            write_lerobot(&arrays, &dir.join("lerobot"))?;
        }
    }
    Ok(())
}

/// The arrays of [`episodes`] as a LeRobot data set in `to` (replaced whole).
fn write_lerobot(arrays: &[(String, Tensor)], to: &Path) -> Result<()> {
    let get = |name: &str| -> Result<&Tensor> {
        arrays
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, t)| t)
            .ok_or_else(|| Error::invalid(name, "not among the arrays"))
    };
    let state = get("observation.state")?.flatten_all()?.to_vec1::<f32>()?;
    let action = get("action")?.flatten_all()?.to_vec1::<f32>()?;
    let episode = get("episode_index")?.to_vec1::<i64>()?;
    let tmp = to.with_extension("tmp");
    let _ = std::fs::remove_dir_all(&tmp);
    let frames = suffice::data::lerobot::Frames {
        state: &state,
        state_dim: 2,
        action: &action,
        action_dim: 1,
        episode: &episode,
        fps: (1.0 / DT).round() as u32,
    };
    suffice::data::lerobot::write(&tmp, &frames)?;
    let _ = std::fs::remove_dir_all(to);
    std::fs::rename(&tmp, to).map_err(|e| Error::io(to, e))
}

/// The faulty analytic model's change of state over one interval (semi-implicit Euler,
/// no friction, the mass 30 % high): input `(θ, ω, u)`, output `(Δθ, Δω)`.
pub struct FaultyDelta;

impl Module for FaultyDelta {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let p = Pendulum::faulty();
        let i = p.mass * p.length * p.length;
        let (th, om, u) = (
            xs.narrow(1, 0, 1)?,
            xs.narrow(1, 1, 1)?,
            xs.narrow(1, 2, 1)?,
        );
        let u = u.clamp(-U_MAX, U_MAX)?;
        let accel = ((th.sin()? * (p.mass * 9.81 * p.length))? + u)?.affine(1.0 / i, 0.0)?;
        let d_om = accel.affine(DT, 0.0)?;
        let d_th = (om + &d_om)?.affine(DT, 0.0)?;
        Tensor::cat(&[d_th, d_om], 1)
    }
}
