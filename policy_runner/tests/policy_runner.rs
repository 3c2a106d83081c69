//! The trainer and the policy on small synthetic data in the exporter's real `.npz` format.

mod common;

use std::collections::BTreeMap;
use std::process::Command;

use candle_core::{Device, Tensor};
use common::{load, tiny_model, tiny_train, write_tmp, Spec};
use policy_runner::data::Dataset;
use policy_runner::model::{self, Params};
use policy_runner::train::{TrainConfig, Trainer};
use policy_runner::{flatten_obs, standard_obs_keys, CheckpointMeta, Error, ObsKey, Policy};

fn trainer(dir: &std::path::Path, seed: u64, steps: u64) -> Trainer {
    let data = load(dir, &Spec::new(4));
    let m = tiny_model(data.obs_dim());
    Trainer::new(data, m, tiny_train(seed, steps), "test".into()).unwrap()
}

#[test]
fn same_seed_gives_bit_identical_checkpoints() {
    let tmp = tempfile::tempdir().unwrap();
    let mut bytes = Vec::new();
    for (run, seed) in [("a", 5), ("b", 5), ("c", 6)] {
        let out = tmp.path().join(run);
        let mut t = trainer(tmp.path(), seed, 4);
        t.run(&out, |_| {}).unwrap();
        bytes.push(std::fs::read(out.join("last.safetensors")).unwrap());
    }
    assert_eq!(bytes[0], bytes[1], "same seed, same bytes");
    assert_ne!(bytes[0], bytes[2], "another seed, other weights");
    // The initialisation alone too, on the full-size configuration's shapes.
    let cfg = model::ModelConfig::robomimic(16);
    assert_eq!(Params::init(&cfg, 1), Params::init(&cfg, 1));
}

/// A model and schedule that learn the synthetic data within a few hundred steps.
fn learnable(obs_dim: usize, steps: u64) -> (model::ModelConfig, TrainConfig) {
    let m = model::ModelConfig {
        hidden: 16,
        modes: 3,
        ..tiny_model(obs_dim)
    };
    let tc = TrainConfig {
        steps,
        batch: 16,
        ckpt_every: steps / 2,
        log_every: 50,
        lr: 3e-3,
        ..TrainConfig::new(1)
    };
    (m, tc)
}

#[test]
fn loss_falls_on_learnable_synthetic_data() {
    let tmp = tempfile::tempdir().unwrap();
    let mut spec = Spec::new(6);
    spec.steps = 20;
    let data = load(tmp.path(), &spec);
    let (m, tc) = learnable(data.obs_dim(), 300);
    let mut t = Trainer::new(data, m, tc, "test".into()).unwrap();
    let mut losses = Vec::new();
    let summary = t
        .run(&tmp.path().join("out"), |p| losses.push(p.loss))
        .unwrap();
    let first: f32 = losses[..20].iter().sum::<f32>() / 20.0;
    let last: f32 = losses[losses.len() - 20..].iter().sum::<f32>() / 20.0;
    assert!(last < first - 3.0, "loss {first} → {last}");
    let v0 = t.meta().losses[0].valid_loss.unwrap();
    let v1 = summary.valid_loss.unwrap();
    assert!(v1.is_finite() && v0.is_finite());
    // The log has a line per 50 steps; checkpoints at 150 and 300 with their sidecars.
    let log = std::fs::read_to_string(tmp.path().join("out/log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 6);
    for step in [150, 300] {
        let ck = tmp.path().join(format!("out/ckpt_{step}.safetensors"));
        let meta = CheckpointMeta::read(&ck).unwrap();
        assert_eq!(meta.step, step);
        assert_eq!(meta.task, "square");
        assert_eq!(meta.data_sha256.len(), 64);
        assert_eq!(meta.max_delta_pos_m, 0.05);
        assert!(meta.losses.iter().all(|r| r.valid_loss.is_some()));
    }
    let cfg: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("out/config.json")).unwrap())
            .unwrap();
    assert_eq!(cfg["train"]["lr"], 3e-3);
    assert_eq!(cfg["data"]["obs_keys"][3]["name"], "object");
}

/// The scripted operator hardly rotates about x and y on Coffee: those action columns vary by
/// 1e-5. Fitted, their scales collapse to `min_std` and their log-likelihood swamps the loss; held,
/// they are left out of the loss and the policy emits exactly the constant.
#[test]
fn constant_action_components_are_held_not_learned() {
    let tmp = tempfile::tempdir().unwrap();
    let mut spec = Spec::new(6);
    spec.steps = 20;
    spec.constant_actions = vec![(3, 0.0), (4, 0.25)];
    let run = |hold: Option<f64>, out: &str| {
        let data = load(tmp.path(), &spec);
        let (m, mut tc) = learnable(data.obs_dim(), 200);
        tc.hold_action_std = hold;
        let mut t = Trainer::new(data, m, tc, "test".into()).unwrap();
        t.run(&tmp.path().join(out), |_| {}).unwrap();
        tmp.path().join(out).join("last.safetensors")
    };
    let held = run(Some(1e-3), "held");
    let meta = CheckpointMeta::read(&held).unwrap();
    assert_eq!(
        meta.model.constant_actions,
        vec![None, None, None, Some(0.0), Some(0.25), None, None]
    );
    let data = load(tmp.path(), &spec);
    let mut policy = Policy::load(&held).unwrap();
    let d = &data.valid[0];
    for t in 0..d.len {
        let a = policy
            .act(&d.obs[t * data.obs_dim()..(t + 1) * data.obs_dim()])
            .unwrap();
        assert_eq!((a[3], a[4]), (0.0, 0.25), "step {t}: {a:?}");
    }
    // Learned instead (robomimic's way), the same columns are only approximately constant.
    let learned = run(None, "learned");
    assert!(CheckpointMeta::read(&learned)
        .unwrap()
        .model
        .constant_actions
        .is_empty());
    let mut policy = Policy::load(&learned).unwrap();
    let a = policy.act(&d.obs[..data.obs_dim()]).unwrap();
    assert_ne!((a[3], a[4]), (0.0, 0.25));
}

#[test]
fn resume_continues_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let straight = tmp.path().join("straight");
    trainer(tmp.path(), 9, 6).run(&straight, |_| {}).unwrap();
    let split = tmp.path().join("split");
    trainer(tmp.path(), 9, 3).run(&split, |_| {}).unwrap();
    let data = Dataset::load(&tmp.path().join("demos.npz"), "square").unwrap();
    let mut t = Trainer::resume(
        data,
        &split.join("ckpt_3.safetensors"),
        tiny_train(9, 6),
        "test".into(),
    )
    .unwrap();
    assert_eq!(t.step_count(), 3);
    t.run(&split, |_| {}).unwrap();
    for f in [
        "last.safetensors",
        "ckpt_6.safetensors",
        "ckpt_6.optim.safetensors",
    ] {
        assert_eq!(
            std::fs::read(straight.join(f)).unwrap(),
            std::fs::read(split.join(f)).unwrap(),
            "{f}"
        );
    }
    let a = CheckpointMeta::read(&straight.join("last.safetensors")).unwrap();
    let b = CheckpointMeta::read(&split.join("last.safetensors")).unwrap();
    assert_eq!(a.losses, b.losses);
    // Resuming with another learning rate is refused (the continuation would differ).
    let data = Dataset::load(&tmp.path().join("demos.npz"), "square").unwrap();
    let other = TrainConfig {
        lr: 1e-2,
        ..tiny_train(9, 6)
    };
    let e =
        Trainer::resume(data, &split.join("ckpt_3.safetensors"), other, "t".into()).unwrap_err();
    assert!(e.to_string().contains("train.lr"), "{e}");
}

fn refusal(spec: &Spec, task: &str) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let p = write_tmp(tmp.path(), "bad.npz", spec);
    Dataset::load(&p, task).unwrap_err().to_string()
}

#[test]
fn bad_data_is_refused_naming_the_field() {
    let ok = Spec::new(3);
    let tmp = tempfile::tempdir().unwrap();
    let d = Dataset::load(&write_tmp(tmp.path(), "ok.npz", &ok), "square").unwrap();
    assert_eq!(d.obs_keys, standard_obs_keys(1, 0));
    assert_eq!((d.train.len(), d.valid.len()), (2, 1));
    assert_eq!(d.train[0].obs.len(), 12 * 16);

    let cases: Vec<(Spec, &str, &str)> = vec![
        (
            Spec {
                skip_key: Some((1, "object".into())),
                ..ok.clone()
            },
            "square",
            "data/demo_1/obs/object",
        ),
        (
            Spec {
                poke: Some((2, "robot0_eef_pos".into(), 3, f64::NAN)),
                ..ok.clone()
            },
            "square",
            "data/demo_2/obs/robot0_eef_pos",
        ),
        (
            Spec {
                poke: Some((0, "actions".into(), 1, f64::INFINITY)),
                ..ok.clone()
            },
            "square",
            "data/demo_0/actions",
        ),
        (ok.clone(), "coffee", "data.env_args.env_name"),
        (
            Spec {
                valid: 3,
                ..ok.clone()
            },
            "square",
            "mask/train",
        ),
        (
            Spec {
                dim_of: Some((1, "object".into(), 14)),
                ..ok.clone()
            },
            "square",
            "data/demo_1/obs/object",
        ),
        (
            Spec {
                dim_of: Some((0, "robot0_eef_quat".into(), 3)),
                ..ok.clone()
            },
            "square",
            "data/demo_0/obs/robot0_eef_quat",
        ),
        (
            Spec {
                action_cols: 6,
                ..ok.clone()
            },
            "square",
            "data/demo_0/actions",
        ),
        (
            Spec {
                no_attributes: true,
                ..ok.clone()
            },
            "square",
            "attributes.json",
        ),
        (
            Spec {
                no_valid_mask: true,
                ..ok.clone()
            },
            "square",
            "mask/valid",
        ),
        (
            Spec {
                fixture: vec![0, 2],
                ..ok.clone()
            },
            "square",
            "data/demo_1/obs/fixture_joint_pos",
        ),
    ];
    for (spec, task, field) in &cases {
        let e = refusal(spec, task);
        assert!(e.contains(field), "expected `{field}` in: {e}");
    }
    // An empty file and a file that is not an .npz name the file.
    let empty = tmp.path().join("empty.npz");
    std::fs::write(&empty, b"").unwrap();
    let e = Dataset::load(&empty, "square").unwrap_err().to_string();
    assert!(e.contains("empty.npz") && e.contains("empty"), "{e}");
    // Every demo with the fixture joint: the key is used, last.
    let d = Dataset::load(
        &write_tmp(
            tmp.path(),
            "fx.npz",
            &Spec {
                fixture: vec![0, 1, 2],
                ..ok.clone()
            },
        ),
        "square",
    )
    .unwrap();
    assert_eq!(d.obs_keys, standard_obs_keys(1, 1));
}

fn trained_checkpoint(dir: &std::path::Path) -> std::path::PathBuf {
    let out = dir.join("run");
    trainer(dir, 2, 3).run(&out, |_| {}).unwrap();
    out.join("last.safetensors")
}

#[test]
fn mismatched_checkpoints_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let ck = trained_checkpoint(tmp.path());
    let p = Policy::load(&ck).unwrap();
    p.meta().check_task("square").unwrap();
    let e = p.meta().check_task("coffee").unwrap_err();
    assert!(matches!(e, Error::TaskMismatch { .. }), "{e}");
    p.meta().check_obs_keys(&standard_obs_keys(1, 0)).unwrap();
    let e = p
        .meta()
        .check_obs_keys(&standard_obs_keys(2, 0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("object[7]") && e.contains("object[14]"), "{e}");
    let e = p
        .meta()
        .check_obs_keys(&standard_obs_keys(1, 1))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("fixture_joint_pos[1]") && e.contains("none"),
        "{e}"
    );

    // A sidecar whose keys do not add up to the weights' input.
    let side = CheckpointMeta::sidecar_path(&ck);
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&side).unwrap()).unwrap();
    meta["obs_keys"][3]["dim"] = 14.into();
    std::fs::write(&side, serde_json::to_vec(&meta).unwrap()).unwrap();
    let e = Policy::load(&ck).unwrap_err().to_string();
    assert!(e.contains("obs_keys"), "{e}");
    // A sidecar for a bigger model than the weights.
    meta["obs_keys"][3]["dim"] = 7.into();
    meta["model"]["hidden"] = 9.into();
    std::fs::write(&side, serde_json::to_vec(&meta).unwrap()).unwrap();
    let e = Policy::load(&ck).unwrap_err().to_string();
    assert!(e.contains("rnn.weight_ih_l0") && e.contains("shape"), "{e}");
    // No sidecar.
    std::fs::remove_file(&side).unwrap();
    let e = Policy::load(&ck).unwrap_err().to_string();
    assert!(e.contains("last.json"), "{e}");
    // Not a safetensors file.
    std::fs::create_dir_all(tmp.path().join("2")).unwrap();
    let ck2 = trained_checkpoint(&tmp.path().join("2"));
    std::fs::write(&ck2, b"garbage").unwrap();
    let e = Policy::load(&ck2).unwrap_err().to_string();
    assert!(e.contains("safetensors"), "{e}");
}

#[test]
#[allow(clippy::needless_range_loop)] // indices into both the policy's and candle's outputs
fn act_gives_seven_actions_in_range_and_matches_the_training_forward() {
    let tmp = tempfile::tempdir().unwrap();
    let ck = trained_checkpoint(tmp.path());
    let mut p = Policy::load(&ck).unwrap();
    assert_eq!(p.obs_dim(), 16);
    let e = p.act(&[0.0; 15]).unwrap_err().to_string();
    assert!(e.contains("length 15"), "{e}");
    assert!(p.act(&[f32::NAN; 16]).is_err());

    // The observation through flatten_obs, as the node builds it.
    let keys: Vec<ObsKey> = p.meta().obs_keys.clone();
    let mut values = BTreeMap::new();
    for k in &keys {
        values.insert(k.name.clone(), vec![0.1; k.dim]);
    }
    let obs = flatten_obs(&keys, &values).unwrap();
    p.reset();
    for _ in 0..9 {
        let a = p.act(&obs).unwrap();
        assert_eq!(a.len(), 7);
        assert!(a.iter().all(|x| (-1.0..=1.0).contains(x)), "{a:?}");
    }
    // Same seed, same actions; reset restarts the state.
    p.set_seed(3);
    p.reset();
    let a: Vec<[f32; 7]> = (0..5).map(|_| p.act(&obs).unwrap()).collect();
    p.set_seed(3);
    p.reset();
    let b: Vec<[f32; 7]> = (0..5).map(|_| p.act(&obs).unwrap()).collect();
    assert_eq!(a, b);

    // Step by step, the means equal the training forward on the same window (T = seq_len,
    // from zero state), and the state resets after seq_len steps.
    let (meta, params) = policy_runner::checkpoint::load(&ck).unwrap();
    let cfg = meta.model.clone();
    let t = cfg.seq_len;
    let window: Vec<f32> = (0..t)
        .flat_map(|s| obs.iter().map(move |x| x + 0.05 * s as f32))
        .collect();
    let tens = params.tensors().unwrap();
    let o = Tensor::from_vec(window.clone(), (t, cfg.obs_dim), &Device::Cpu).unwrap();
    let h = model::rnn_forward(&cfg, &tens, &o, t, 1).unwrap();
    let (mean, _, logits) = model::gmm_head(&cfg, &tens, &h).unwrap();
    let mean = mean.to_vec3::<f32>().unwrap();
    let logits = logits.to_vec2::<f32>().unwrap();
    p.reset();
    for round in 0..2 {
        for s in 0..t {
            let d = p
                .distribution(&window[s * cfg.obs_dim..(s + 1) * cfg.obs_dim])
                .unwrap();
            for k in 0..cfg.modes {
                for j in 0..7 {
                    assert!(
                        (d.means[k][j] - mean[s][k][j]).abs() < 1e-5,
                        "round {round} step {s}"
                    );
                }
            }
            let z: f32 = logits[s].iter().map(|l| l.exp()).sum();
            assert!((d.weights[0] - logits[s][0].exp() / z).abs() < 1e-5);
        }
    }
}

#[test]
fn flatten_obs_names_the_missing_key() {
    let keys = standard_obs_keys(1, 1);
    let mut v = BTreeMap::new();
    for k in &keys[..4] {
        v.insert(k.name.clone(), vec![0.0; k.dim]);
    }
    let e = flatten_obs(&keys, &v).unwrap_err();
    assert!(
        matches!(&e, Error::MissingObs { key } if key == "fixture_joint_pos"),
        "{e}"
    );
}

#[test]
fn cli_trains_refuses_and_falls_to_the_node() {
    let exe = env!("CARGO_BIN_EXE_policy_runner");
    let tmp = tempfile::tempdir().unwrap();
    let data = write_tmp(tmp.path(), "demos.npz", &Spec::new(3));
    let out = tmp.path().join("out");
    let args = |task: &str| {
        let mut c = Command::new(exe);
        c.args(["train", "--data"])
            .arg(&data)
            .args(["--task", task, "--out"])
            .arg(&out)
            .args([
                "--seed",
                "1",
                "--steps",
                "4",
                "--batch",
                "5",
                "--ckpt-every",
                "2",
            ])
            .args([
                "--threads",
                "1",
                "--hidden",
                "8",
                "--layers",
                "1",
                "--modes",
                "2",
                "--seq-len",
                "3",
            ]);
        c
    };
    let r = args("square").output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let stdout = String::from_utf8(r.stdout).unwrap();
    let last: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(last["steps"], 4);
    for f in [
        "config.json",
        "log.jsonl",
        "ckpt_2.safetensors",
        "ckpt_4.json",
        "last.safetensors",
        "last.json",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let p = Policy::load(&out.join("last.safetensors")).unwrap();
    assert_eq!(
        (
            p.meta().model.hidden,
            p.meta().model.layers,
            p.meta().model.seq_len
        ),
        (8, 1, 3)
    );
    assert_eq!(p.meta().train.threads, 1);

    let r = args("coffee").output().unwrap();
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("env_name") && err.contains("coffee"), "{err}");

    // Any other first argument goes to the node (without the feature: exit 2 and a message).
    if cfg!(not(feature = "node")) {
        let r = Command::new(exe)
            .args(["--ros-args", "-p", "checkpoint:=x"])
            .output()
            .unwrap();
        assert_eq!(r.status.code(), Some(2));
        assert!(String::from_utf8_lossy(&r.stderr).contains("feature `node`"));
    }
}

#[test]
fn reads_a_numpy_savez_file() {
    // Written by numpy.savez (unicode masks, ZIP64 local headers) plus attributes.json.
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/numpy_savez.npz");
    let d = Dataset::load(&p, "coffee").unwrap();
    assert_eq!(d.obs_keys, standard_obs_keys(1, 1));
    assert_eq!((d.train.len(), d.valid.len()), (2, 1));
    assert_eq!((d.train[1].name.as_str(), d.train[1].len), ("demo_1", 6));
    assert_eq!(d.train[1].obs[2 * 17 + 12], -1.307_753_2_f32);
    assert_eq!(d.valid[0].actions[6 * 7 + 6], -0.268_957_85_f32);
    assert_eq!(d.sha256.len(), 64);
    let e = Dataset::load(&p, "square").unwrap_err().to_string();
    assert!(e.contains("env_name") && e.contains("coffee"), "{e}");
}

/// `--rotations rot6d`: the quaternions of the observation enter the network as the first two
/// columns of their rotation matrix, in training and in the deployed policy alike; a quaternion
/// whose sign flipped (the same rotation; between Coffee demos the pod's did) then gives the
/// same action, where the raw quaternion input does not.
#[test]
#[allow(clippy::needless_range_loop)] // indices into both the policy's and candle's outputs
fn rot6d_inputs_are_the_same_in_training_and_deployment_and_sign_free() {
    let tmp = tempfile::tempdir().unwrap();
    let mut spec = Spec::new(6);
    spec.steps = 20;
    let data = load(tmp.path(), &spec);
    let offsets = policy_runner::quaternion_offsets(&data.obs_keys);
    // robot0_eef_quat after the position, the object's after its position.
    assert_eq!(offsets, vec![3, 12]);
    let obs_dim = data.obs_dim();
    let mut cks = Vec::new();
    for (name, rot6d_at) in [("raw", Vec::new()), ("rot6d", offsets.clone())] {
        let (mut m, tc) = learnable(obs_dim, 200);
        m.rot6d_at = rot6d_at;
        let mut t = Trainer::new(load(tmp.path(), &spec), m, tc, "test".into()).unwrap();
        let mut losses = Vec::new();
        t.run(&tmp.path().join(name), |p| losses.push(p.loss))
            .unwrap();
        let (first, last): (f32, f32) = (losses[..20].iter().sum(), losses[180..].iter().sum());
        assert!(last < first, "{name}: loss {first} → {last}");
        cks.push(tmp.path().join(name).join("last.safetensors"));
    }
    let (meta, _) = policy_runner::checkpoint::load(&cks[1]).unwrap();
    let cfg = meta.model.clone();
    assert_eq!(cfg.rot6d_at, offsets);
    assert_eq!(cfg.input_dim(), obs_dim + 4);
    let p = Policy::load(&cks[1]).unwrap();
    assert_eq!(p.obs_dim(), obs_dim);
    let mut obs: Vec<f32> = (0..obs_dim).map(|i| 0.1 + 0.01 * i as f32).collect();
    let q = [0.2f32, -0.4, 0.5, 0.6];
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    for (i, v) in q.iter().enumerate() {
        obs[12 + i] = v / n;
    }
    assert_first_step_is_the_training_forward(&cks[1], &obs);
    // -q is q's rotation: the same mixture with rot6d, another one with the raw input.
    let mut flipped = obs.clone();
    for v in &mut flipped[12..16] {
        *v = -*v;
    }
    for (ck, same) in [(&cks[1], true), (&cks[0], false)] {
        let mut p = Policy::load(ck).unwrap();
        p.reset();
        let a = p.distribution(&obs).unwrap();
        p.reset();
        let b = p.distribution(&flipped).unwrap();
        assert_eq!(a == b, same, "{}", ck.display());
    }
}

/// The deployed policy's first step from `obs` equals the training forward on the checkpoint's
/// features of `obs`.
#[allow(clippy::needless_range_loop)] // indices into both the policy's and candle's outputs
fn assert_first_step_is_the_training_forward(ck: &std::path::Path, obs: &[f32]) {
    let (meta, params) = policy_runner::checkpoint::load(ck).unwrap();
    let cfg = meta.model;
    let mut x = Vec::new();
    cfg.features_into(obs, &mut x);
    assert_eq!(x.len(), cfg.input_dim());
    let o = Tensor::from_vec(x, (1, cfg.input_dim()), &Device::Cpu).unwrap();
    let h = model::rnn_forward(&cfg, &params.tensors().unwrap(), &o, 1, 1).unwrap();
    let (mean, _, _) = model::gmm_head(&cfg, &params.tensors().unwrap(), &h).unwrap();
    let mean = mean.to_vec3::<f32>().unwrap();
    let mut p = Policy::load(ck).unwrap();
    p.reset();
    let d = p.distribution(obs).unwrap();
    for j in 0..7 {
        assert!((d.means[0][j] - mean[0][0][j]).abs() < 1e-5, "{j}");
    }
}

/// `--relative-positions`: the network also sees each pose (the end effector's, the object's)
/// in the other's frame, in training and in the deployed policy alike; moving the whole scene
/// changes the absolute inputs and not the relative ones.
#[test]
fn relative_positions_are_the_same_in_training_and_deployment() {
    let tmp = tempfile::tempdir().unwrap();
    let mut spec = Spec::new(6);
    spec.steps = 20;
    let data = load(tmp.path(), &spec);
    let offsets = policy_runner::pose_offsets(&data.obs_keys);
    // robot0_eef_pos (then its quaternion), the object's 7.
    assert_eq!(offsets, vec![0, 9]);
    let obs_dim = data.obs_dim();
    let (mut m, tc) = learnable(obs_dim, 200);
    m.relative_at = offsets.clone();
    m.rot6d_at = policy_runner::quaternion_offsets(&data.obs_keys);
    let mut t = Trainer::new(data, m, tc, "test".into()).unwrap();
    let mut losses = Vec::new();
    t.run(&tmp.path().join("rel"), |p| losses.push(p.loss))
        .unwrap();
    let (first, last): (f32, f32) = (losses[..20].iter().sum(), losses[180..].iter().sum());
    assert!(last < first, "loss {first} → {last}");
    let ck = tmp.path().join("rel").join("last.safetensors");
    let (meta, _) = policy_runner::checkpoint::load(&ck).unwrap();
    assert_eq!(meta.model.relative_at, offsets);
    assert_eq!(meta.model.input_dim(), obs_dim + 4 + 6);
    let mut obs: Vec<f32> = (0..obs_dim).map(|i| 0.1 + 0.01 * i as f32).collect();
    assert_first_step_is_the_training_forward(&ck, &obs);
    let mut x = Vec::new();
    meta.model.features_into(&obs, &mut x);
    for at in &offsets {
        obs[*at] += 0.25;
    }
    let mut moved = Vec::new();
    meta.model.features_into(&obs, &mut moved);
    let n = moved.len();
    assert_ne!(x[0], moved[0]);
    for i in n - 6..n {
        assert!((x[i] - moved[i]).abs() < 1e-5, "relative input {i}");
    }
}

/// `--normalize-obs`: the trainer records each network input's mean and standard deviation
/// (+ 1e-3) over the training demos in the checkpoint, and the deployed policy normalizes with
/// them: its step equals the training forward on the normalized input.
#[test]
#[allow(clippy::needless_range_loop)] // indices into both the policy's and candle's outputs
fn normalized_inputs_are_recorded_and_applied_by_the_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let mut spec = Spec::new(6);
    spec.steps = 20;
    let data = load(tmp.path(), &spec);
    let obs_dim = data.obs_dim();
    let first = data.train[0].obs[..obs_dim].to_vec();
    let (m, mut tc) = learnable(obs_dim, 60);
    tc.normalize_obs = true;
    let mut t = Trainer::new(data, m, tc, "test".into()).unwrap();
    t.run(&tmp.path().join("n"), |_| {}).unwrap();
    let ck = tmp.path().join("n/last.safetensors");
    let (meta, params) = policy_runner::checkpoint::load(&ck).unwrap();
    let cfg = meta.model.clone();
    assert!(meta.train.normalize_obs);
    assert_eq!(cfg.obs_mean.len(), obs_dim);
    assert!(cfg.obs_std.iter().all(|s| *s >= 1e-3));
    // A constant input (the synthetic data's object quaternion w) has std exactly 1e-3.
    assert!(
        cfg.obs_std.iter().any(|s| (*s - 1e-3).abs() < 1e-6),
        "{:?}",
        cfg.obs_std
    );
    let mut x = Vec::new();
    cfg.features_into(&first, &mut x);
    for j in 0..obs_dim {
        assert!((x[j] - (first[j] - cfg.obs_mean[j]) / cfg.obs_std[j]).abs() < 1e-6);
    }
    let o = Tensor::from_vec(x, (1, cfg.input_dim()), &Device::Cpu).unwrap();
    let p = params.tensors().unwrap();
    let h = model::rnn_forward(&cfg, &p, &o, 1, 1).unwrap();
    let mean = model::gmm_head(&cfg, &p, &h)
        .unwrap()
        .0
        .to_vec3::<f32>()
        .unwrap();
    let mut policy = Policy::load(&ck).unwrap();
    policy.reset();
    let d = policy.distribution(&first).unwrap();
    for j in 0..7 {
        assert!((d.means[0][j] - mean[0][0][j]).abs() < 1e-5, "{j}");
    }
}

/// The node's choices over one step's mixture: robomimic's draw (`sample`, what `act` does),
/// the heaviest component, and the gripper's expectation over every component (the node's
/// default gripper command: its sign is the likelier of open and closed).
#[test]
fn the_mixture_gives_the_draw_the_heaviest_component_and_the_expected_gripper() {
    let tmp = tempfile::tempdir().unwrap();
    let ck = trained_checkpoint(tmp.path());
    let mut p = Policy::load(&ck).unwrap();
    let obs = vec![0.1f32; p.obs_dim()];
    p.set_seed(9);
    p.reset();
    let acted: Vec<[f32; 7]> = (0..4).map(|_| p.act(&obs).unwrap()).collect();
    p.set_seed(9);
    p.reset();
    let (mut sampled, mut dists) = (Vec::new(), Vec::new());
    for _ in 0..4 {
        let d = p.distribution(&obs).unwrap();
        sampled.push(p.sample(&d));
        dists.push(d);
    }
    assert_eq!(acted, sampled);
    let d = &dists[0];
    let want: f32 = d.weights.iter().zip(&d.means).map(|(w, m)| w * m[6]).sum();
    assert!((d.expected(6) - want).abs() < 1e-6);
    let heaviest = d
        .weights
        .iter()
        .enumerate()
        .fold(
            (0, f32::MIN),
            |b, (i, w)| if *w > b.1 { (i, *w) } else { b },
        )
        .0;
    assert_eq!(d.most_likely(), d.means[heaviest]);
}
