"""Benchmark of the GRoQ-LoCO trainer and policy (``locodata.bc``), single CPU thread.

Measures, each against a baseline run in the same process:

1. training throughput (valid frames/s, forward + backward + Adam) of the chunk-parallel
   trainer against the plain step-by-step reference on the *same* sampled batches of a synthetic
   dataset with ragged episodes; and the same for one dense chunk (every row active, full
   W-history), the steady state of long episodes;
2. policy step latency, single thread, batch 1: onnxruntime on the exported graph (through the
   pre-bound :class:`OnnxRunner`, and through a plain ``session.run``) and the compiled numba
   step (:class:`NativeRunner`) against torch eager on the same step module, plus the full
   ``Policy.step(dict)`` of the three backends;
3. learning: a paper-default model trained on a synthetic dataset with structure; held-out action
   MSE against the mean-action baseline.

Times are thread CPU time (``time.thread_time``), which on a shared machine is closer to what
an idle machine's wall clock shows; wall-clock frames/s are printed too.

Run:  python benchmarks/bc.py            (about 3-5 minutes on a 2-core x86 box)
      python benchmarks/bc.py --quick    (smaller everything, well under a minute)

The last line printed is a JSON object with ``train_frames_per_s``, ``reference_frames_per_s``,
``speedup``, ``step_us_onnx``, ``step_us_torch``, ``step_us_numba`` and the other numbers.
"""

from __future__ import annotations

import argparse
import copy
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import locodata
from locodata.bc import (
    AdaptiveLoss,
    GroqLoco,
    GroqLocoConfig,
    NativeRunner,
    Policy,
    PolicyStep,
    TrainConfig,
    export_native,
    export_onnx,
    load_model,
    train,
)
from locodata.bc.deploy.export import OnnxRunner
from locodata.bc.training.epoch import EpochBatch, train_on_batch
from locodata.bc.training.reference import ReferenceRunner, reference_train_on_batch
from locodata.dataset.synthetic import make_synthetic_dataset

SIGNALS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")


def _timed(fn):
    t_cpu, t_wall = time.thread_time(), time.perf_counter()
    out = fn()
    return out, time.thread_time() - t_cpu, time.perf_counter() - t_wall


def bench_training(ds, batch_size: int, epochs: int, seed: int = 0) -> dict:
    """Both trainers on the same batches (independent copies of the same initial weights)."""
    loader = locodata.Loader(ds, batch_size=batch_size, normalize=True, seed=seed)
    torch.manual_seed(seed)
    fast = (GroqLoco(GroqLocoConfig()), AdaptiveLoss(12))
    ref = copy.deepcopy(fast)
    opts = [torch.optim.Adam([*m.parameters(), *lf.parameters()], lr=1e-3) for m, lf in (fast, ref)]
    totals = {"fast": [0, 0.0, 0.0], "ref": [0, 0.0, 0.0]}
    for epoch in range(epochs):
        batch = EpochBatch.from_loader(loader.sample(np.random.default_rng([seed, epoch])))
        for key, (m, lf), opt, run in (("fast", fast, opts[0], train_on_batch),
                                       ("ref", ref, opts[1], reference_train_on_batch)):
            res, cpu, wall = _timed(lambda m=m, lf=lf, opt=opt, run=run, b=batch: run(
                m, lf, opt, b, tbptt=20, warm=False))
            totals[key][0] += res.frames
            totals[key][1] += cpu
            totals[key][2] += wall
    fps = {k: v[0] / v[1] for k, v in totals.items()}
    wall = {k: v[0] / v[2] for k, v in totals.items()}
    return {"train_frames_per_s": fps["fast"], "reference_frames_per_s": fps["ref"],
            "speedup": fps["fast"] / fps["ref"], "train_frames_per_s_wall": wall["fast"],
            "reference_frames_per_s_wall": wall["ref"], "train_batch": batch_size,
            "train_epochs": epochs, "train_frames": totals["fast"][0]}


def bench_dense_chunk(rows: int, repeats: int) -> dict:
    """One 20-step chunk, every row active with a full W=100 history: fwd + bwd + Adam."""
    torch.manual_seed(1)
    model, loss_fn = GroqLoco(GroqLocoConfig()), AdaptiveLoss(12)
    opt = torch.optim.Adam([*model.parameters(), *loss_fn.parameters()], lr=1e-3)
    obs, target = torch.randn(rows, 20, 57), torch.randn(rows, 20, 12)
    mask = torch.ones(rows, 20, dtype=torch.bool)
    with torch.no_grad():
        state = model.initial_state(rows)
        for _ in range(6):
            _, state = model.forward_chunk(torch.randn(rows, 20, 57), state)
    runner = ReferenceRunner(model)
    ref_state = runner.initial_state(rows)
    ref_state.obs_buf.copy_(state.obs_hist)
    ref_state.gru_buf.copy_(state.gru_hist)
    ref_state.valid[:] = True
    ref_state.h.copy_(state.h)

    def fast_step():
        opt.zero_grad()
        pred, _ = model.forward_chunk(obs, state)
        loss_fn(pred, target, mask).backward()
        opt.step()

    def ref_step():
        opt.zero_grad()
        pred, _ = runner.run(obs, state=ref_state)
        loss_fn(pred, target, mask).backward()
        opt.step()

    best = {}
    for _ in range(repeats):
        for name, fn in (("fast", fast_step), ("ref", ref_step)):
            best[name] = min(best.get(name, float("inf")), _timed(fn)[1])
    return {"dense_rows": rows, "dense_chunk_s": best["fast"], "dense_reference_chunk_s":
            best["ref"], "dense_speedup": best["ref"] / best["fast"]}


def _per_step_us(fn, steps: int, repeats: int) -> float:
    for _ in range(50):
        fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.thread_time()
        for _ in range(steps):
            fn()
        best = min(best, (time.thread_time() - t) / steps)
    return best * 1e6


def bench_latency(run: Path, steps: int, repeats: int) -> dict:
    """Single-thread, batch-1 step latency of the exported graph and of torch eager."""
    torch.set_num_threads(1)
    export_onnx(run)
    native_path = export_native(run)
    model, _, mean, std = load_model(run)
    step = PolicyStep(model, mean, std).eval()
    vec = mean[None].clone()
    state = list(step.initial_state(1))

    def torch_step():
        nonlocal state
        with torch.inference_mode():
            out = step(vec, *state)
        state = list(out[1:])

    ort = OnnxRunner(run / "policy.onnx", num_envs=1, threads=1)
    vec_np = vec.numpy()
    # the same graph through the plain session.run (numpy dicts in, fresh arrays out): what the
    # pre-bound runner saves
    sess, names = ort.session, list(ort.state_names)
    outs = ["action", *[f"next_{n}" for n in names]]
    plain_state = {n: np.zeros_like(v) for n, v in ort.state.items()}

    def plain_step():
        nonlocal plain_state
        got = sess.run(outs, {"obs": vec_np, **plain_state})
        plain_state = dict(zip(names, got[1:], strict=True))

    out = {"step_us_torch": _per_step_us(torch_step, steps, repeats),
           "step_us_onnx": _per_step_us(lambda: ort.step(vec_np), steps, repeats),
           "step_us_onnx_session_run": _per_step_us(plain_step, steps, repeats)}
    native = NativeRunner(native_path, num_envs=1)
    out["step_us_numba"] = _per_step_us(lambda: native.step(vec_np), steps, repeats)
    ds_obs = {k: np.zeros(w, np.float32) for k, w in
              (("joint_pos", 12), ("joint_vel", 12), ("projected_gravity", 3),
               ("base_ang_vel", 3), ("command", 3))}
    for backend in ("torch", "onnx", "numba"):
        policy = Policy.load(run, backend=backend, threads=1)
        policy.reset()
        out[f"policy_step_us_{backend}"] = _per_step_us(lambda p=policy: p.step(ds_obs), steps,
                                                        repeats)
    # the machine's speed, for scaling: one tiny torch op, and an onnxruntime call of a graph
    # with the same inputs and outputs that only copies them (Identity nodes)
    one = torch.zeros(1)
    out["torch_scalar_op_us"] = _per_step_us(lambda: one + 1, steps * 4, repeats)
    out["onnx_identity_call_us"] = _identity_call_us(ort, steps, repeats)
    return out


def _identity_call_us(runner: OnnxRunner, steps: int, repeats: int) -> float:
    """An onnxruntime call of a graph with the policy's inputs and outputs that only copies
    them (Identity nodes), bound the way :class:`OnnxRunner` binds the policy: the floor."""
    import onnx
    import onnx.helper as oh
    import onnxruntime

    sess = runner.session
    types = {"tensor(float)": onnx.TensorProto.FLOAT, "tensor(int64)": onnx.TensorProto.INT64}
    ins = [oh.make_tensor_value_info(i.name, types[i.type], i.shape) for i in sess.get_inputs()]
    outs = [oh.make_tensor_value_info(f"{i.name}_out", types[i.type], i.shape)
            for i in sess.get_inputs()]
    nodes = [oh.make_node("Identity", [i.name], [f"{i.name}_out"]) for i in sess.get_inputs()]
    model = oh.make_model(oh.make_graph(nodes, "identity", ins, outs),
                          opset_imports=[oh.make_opsetid("", 17)])
    so = onnxruntime.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    ident = onnxruntime.InferenceSession(model.SerializeToString(), so,
                                         providers=["CPUExecutionProvider"])
    feeds = {"obs": np.zeros((1, sess.get_inputs()[0].shape[1]), np.float32), **runner.state}
    io = ident.io_binding()
    keep = []
    for name, arr in feeds.items():
        src = onnxruntime.OrtValue.ortvalue_from_numpy(arr)
        dst = onnxruntime.OrtValue.ortvalue_from_numpy(np.empty_like(arr))
        keep += [src, dst]
        io.bind_ortvalue_input(name, src)
        io.bind_ortvalue_output(f"{name}_out", dst)
    return _per_step_us(lambda: ident.run_with_iobinding(io), steps, repeats)


def bench_learning(data: str, out: Path, epochs: int, batch: int) -> dict:
    rep = train(TrainConfig(data=data, out=str(out), steps=epochs, batch=batch, warmup=10,
                            val_fraction=0.2, log_every=max(1, epochs // 5), save_every=epochs))
    return {"learn_epochs": rep.epochs, "learn_batch": batch, "loss_first": rep.loss_first,
            "loss_last": rep.loss_last, "val_action_mse": rep.val_action_mse,
            "val_baseline_mse": rep.val_baseline_mse,
            "val_mse_ratio": rep.val_baseline_mse / rep.val_action_mse}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (CI smoke run)")
    ap.add_argument("--batch", type=int, default=None, help="training-throughput batch")
    args = ap.parse_args()
    torch.set_num_threads(1)
    q = args.quick
    batch = args.batch or (16 if q else 100)
    with tempfile.TemporaryDirectory(prefix="locodata-bench-bc-") as tmp:
        tmp = Path(tmp)
        ds = make_synthetic_dataset(tmp / "ds", robots=["go1", "aliengo", "stoch3", "b2"],
                                    terrains=["flat", "stairs:0.13", "stairs:0.17"],
                                    episodes_per_group=3 if q else max(12, -(-batch // 12)),
                                    length=(60, 200) if q else (100, 500), seed=0)
        print(f"dataset: {ds.num_episodes} episodes, {ds.num_frames} frames "
              f"(lengths {int(ds.lengths.min())}-{int(ds.lengths.max())})", flush=True)
        res: dict = {"machine_threads": torch.get_num_threads()}
        res.update(bench_training(ds, batch, epochs=1 if q else 2))
        print(f"training  fast {res['train_frames_per_s']:,.0f} frames/s   reference "
              f"{res['reference_frames_per_s']:,.0f} frames/s   speedup {res['speedup']:.1f}x"
              f"   (wall {res['train_frames_per_s_wall']:,.0f} / "
              f"{res['reference_frames_per_s_wall']:,.0f})", flush=True)
        res.update(bench_dense_chunk(64 if q else 400, repeats=1 if q else 3))
        print(f"dense chunk ({res['dense_rows']} rows, full history)  fast "
              f"{res['dense_chunk_s']:.3f} s   reference {res['dense_reference_chunk_s']:.3f} s"
              f"   speedup {res['dense_speedup']:.1f}x", flush=True)
        res.update(bench_learning(str(ds.uri), tmp / "run", epochs=6 if q else 40,
                                  batch=8 if q else 16))
        print(f"learning  loss {res['loss_first']:+.4f} -> {res['loss_last']:+.4f}   held-out "
              f"action MSE {res['val_action_mse']:.5f} vs mean-action {res['val_baseline_mse']:.5f}"
              f" ({res['val_mse_ratio']:.1f}x better)", flush=True)
        res.update(bench_latency(tmp / "run", steps=200 if q else 1000, repeats=3 if q else 7))
        print(f"latency   onnxruntime {res['step_us_onnx']:.0f} us (plain session.run "
              f"{res['step_us_onnx_session_run']:.0f} us)   torch eager "
              f"{res['step_us_torch']:.0f} us   compiled (numba) {res['step_us_numba']:.0f} us"
              f"   Policy.step(dict): onnx {res['policy_step_us_onnx']:.0f} us, numba "
              f"{res['policy_step_us_numba']:.0f} us, torch {res['policy_step_us_torch']:.0f} us"
              f"   (machine scale: one torch scalar op {res['torch_scalar_op_us']:.1f} us, an"
              f" onnxruntime call copying the same inputs {res['onnx_identity_call_us']:.0f} us)",
              flush=True)
    print(json.dumps({k: round(v, 6) if isinstance(v, float) else v for k, v in res.items()}))


if __name__ == "__main__":
    main()
