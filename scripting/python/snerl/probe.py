"""Linear probes: what a frozen representation knows about the scene (``snerl probe``).

Every scene of a dataset is encoded by a pixel encoder (a pretraining checkpoint's, or a
random one) into two representations: ``z`` (the encoder's output) and ``conv`` (the last
convolution's feature maps of each view, average-pooled to a P x P grid). Ridge regressions
in closed form (numpy only) then predict Meta-World state quantities (hand position, gripper
opening, object positions) from each representation; the report is the R^2 on whole
held-out episodes, at several probe training sizes. See docs/datasets.md, "Probes".

Library use::

    from snerl import probe
    enc = probe.load_encoder("runs/snerl/checkpoint.safetensors", "data/window-open")
    report = probe.probe(enc, "data/window-open", seed=0)
    probe.write_outputs(report, "runs/snerl/probe")

:func:`encode_dataset` and :func:`probe_arrays` are the two halves of :func:`probe`;
:func:`ridge_solve`, :func:`ridge_cv` and :func:`r2_score` the numerics.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from snerl.errors import InputError

# Meta-World v3 observation layout: [0:3] hand, [3] gripper, [4:7] object 1, [7:11] its
# quaternion, [11:14] object 2, [14:18] its quaternion, [18:36] the previous frame's [0:18],
# [36:39] goal.
TARGETS = (("hand_x", 0), ("hand_y", 1), ("hand_z", 2), ("gripper", 3),
           ("obj1_x", 4), ("obj1_y", 5), ("obj1_z", 6),
           ("obj2_x", 11), ("obj2_y", 12), ("obj2_z", 13))
DEFAULT_SIZES = (50, 200, "all")
DEFAULT_RIDGE = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5)
REPRESENTATIONS = ("z", "conv")
# A target whose spread over the whole dataset is below this is constant (R^2 undefined).
CONSTANT_STD = 1e-6


class ProbeError(InputError):
    """Bad input to a probe; the message names the file or field and what was expected."""


# ---------------------------------------------------------------------------------------
# Ridge regression in closed form


def ridge_solve(X: np.ndarray, Y: np.ndarray, lam: float, form: str = "auto") -> np.ndarray:
    """Weights W [F, T] minimising |X W - Y|^2 + lam |W|^2 (no intercept: centre first).

    ``form="primal"`` solves (X^T X + lam I) W = X^T Y, ``"dual"`` W = X^T (X X^T + lam I)^-1 Y
    (the same W, cheaper with fewer samples than features); ``"auto"`` picks the cheaper.
    """
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    n, f = X.shape
    if form == "auto":
        form = "dual" if n < f else "primal"
    if form == "primal":
        return np.linalg.solve(X.T @ X + lam * np.eye(f), X.T @ Y)
    if form == "dual":
        return X.T @ np.linalg.solve(X @ X.T + lam * np.eye(n), Y)
    raise InputError(f"ridge_solve: form {form!r}, expected 'primal', 'dual' or 'auto'")


class RidgePath:
    """Ridge predictions for many lambdas from one eigendecomposition (of X^T X or X X^T)."""

    def __init__(self, X: np.ndarray, Y: np.ndarray):
        X = np.asarray(X, dtype=np.float64)
        Y = np.asarray(Y, dtype=np.float64)
        self.X = X
        self.dual = X.shape[0] < X.shape[1]
        gram = X @ X.T if self.dual else X.T @ X
        self.evals, self.Q = np.linalg.eigh(gram)
        self.evals = np.maximum(self.evals, 0.0)
        self.B = self.Q.T @ (Y if self.dual else X.T @ Y)  # [n or F, T]

    def predict(self, Xv: np.ndarray, lams) -> np.ndarray:
        """Predictions [L, nv, T] on ``Xv`` for each lambda of ``lams``."""
        Xv = np.asarray(Xv, dtype=np.float64)
        A = (Xv @ self.X.T) @ self.Q if self.dual else Xv @ self.Q
        return np.stack([A @ (self.B / (self.evals + lam)[:, None]) for lam in lams])


def r2_score(y: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """R^2 per column: 1 - SS_res / SS_tot (about the truth's own mean); NaN where SS_tot = 0."""
    y = np.asarray(y, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    if y.ndim == 1:
        return r2_score(y[:, None], pred.reshape(-1, 1))[0]
    ss_res = ((y - pred) ** 2).sum(0)
    ss_tot = ((y - y.mean(0)) ** 2).sum(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0), np.nan)


def _stats(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = A.mean(0)
    std = A.std(0)
    return mean, np.where(std > 1e-12, std, 1.0)


def _folds(groups: np.ndarray, k: int) -> tuple[list[np.ndarray], str]:
    """Validation index sets: whole groups (episodes) dealt round-robin into ``k`` folds; with
    a single group, contiguous blocks of scenes instead (``cv`` says which)."""
    uniq = np.unique(groups)
    if len(uniq) >= 2:
        k = min(k, len(uniq))
        fold_of = {g: i % k for i, g in enumerate(uniq)}
        ids = np.array([fold_of[g] for g in groups])
        return [np.flatnonzero(ids == i) for i in range(k)], "episodes"
    n = len(groups)
    k = max(2, min(k, n // 2))
    return [a for a in np.array_split(np.arange(n), k) if len(a)], "scene-blocks"


def ridge_cv(X: np.ndarray, Y: np.ndarray, groups: np.ndarray, lams, folds: int = 5):
    """Lambda per target (column of Y) minimising the out-of-fold squared error, folds made
    of whole ``groups``; each fold is standardised with its own training part's statistics.

    Returns ``(best_lambda [T], cv_mse [L, T], cv)``, ``cv`` being ``"episodes"`` or
    ``"scene-blocks"`` (only one episode to train on).
    """
    lams = list(lams)
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    val_sets, cv = _folds(np.asarray(groups), folds)
    sse = np.zeros((len(lams), Y.shape[1]))
    for val in val_sets:
        tr = np.setdiff1d(np.arange(len(X)), val)
        xm, xs = _stats(X[tr])
        ym, ys = _stats(Y[tr])
        path = RidgePath((X[tr] - xm) / xs, (Y[tr] - ym) / ys)
        pred = path.predict((X[val] - xm) / xs, lams)
        sse += (((Y[val] - ym) / ys - pred) ** 2).sum(1)
    mse = sse / len(X)
    return np.array(lams)[mse.argmin(0)], mse, cv


def fit_predict(Xtr, Ytr, groups, Xte, lams, folds: int = 5) -> tuple[np.ndarray, np.ndarray, str]:
    """Standardise with the training split, choose lambda per target by episode CV, fit on
    all of the training split, predict ``Xte`` (in the targets' units).

    Returns ``(predictions [nte, T], lambda [T], cv)``.
    """
    Xtr = np.asarray(Xtr, dtype=np.float64)
    Ytr = np.asarray(Ytr, dtype=np.float64)
    if len(lams) > 1:
        best, _, cv = ridge_cv(Xtr, Ytr, groups, lams, folds)
    else:
        best, cv = np.full(Ytr.shape[1], float(lams[0])), "none"
    xm, xs = _stats(Xtr)
    ym, ys = _stats(Ytr)
    Xs, Xt = (Xtr - xm) / xs, (np.asarray(Xte, dtype=np.float64) - xm) / xs
    Ys = (Ytr - ym) / ys
    pred = np.empty((len(Xt), Ytr.shape[1]))
    for lam in np.unique(best):
        cols = np.flatnonzero(best == lam)
        pred[:, cols] = Xt @ ridge_solve(Xs, Ys[:, cols], float(lam))
    return pred * ys + ym, best, cv


def spread(F: np.ndarray) -> dict:
    """Across-scene std (per dimension over scenes, mean over dimensions), within std (over
    the dimensions of one vector, mean over scenes) and their ratio."""
    F = np.asarray(F, dtype=np.float64)
    across = float(F.std(0).mean())
    within = float(F.std(1).mean())
    return {"across_scene_std": across, "within_std": within,
            "ratio": across / within if within > 0 else None, "dim": int(F.shape[1])}


# ---------------------------------------------------------------------------------------
# Encoders, datasets, splits


def encoder_config(image_size) -> dict:
    """The encoder config of the random-encoder baseline for images of ``image_size``."""
    h, w = image_size
    return {"image_size": [int(h), int(w)]}


def load_encoder(spec: str, dataset, seed: int = 0):
    """``random`` (a freshly initialised encoder for the dataset's image size, from ``seed``)
    or the path of a pretraining checkpoint (SNeRL or NeRF-RL)."""
    from snerl._snerl import PixelEncoder

    if spec == "random":
        return PixelEncoder.random(json.dumps(encoder_config(open_dataset(dataset).meta["image_size"])),
                                   int(seed))
    path = Path(spec)
    if not path.is_file():
        raise ProbeError(f"{path}: checkpoint not found (expected a pretraining "
                         "checkpoint.safetensors or 'random')")
    try:
        return PixelEncoder.load(str(path))
    except OSError as e:
        raise ProbeError(f"{path}: cannot read the checkpoint ({e})") from e


def open_dataset(dataset):
    """A :class:`snerl.store.Dataset` (from a path) checked for what a probe needs."""
    from snerl.store import Dataset, DatasetError

    if not isinstance(dataset, Dataset):
        root = Path(dataset)
        if not root.is_dir():
            raise ProbeError(f"{root}: dataset directory not found")
        try:
            dataset = Dataset(root)
        except DatasetError as e:
            raise ProbeError(str(e)) from e
    if len(dataset) == 0:
        raise ProbeError(f"{dataset.root / 'meta.json'}: field 'shards': no episodes written")
    state_dim = dataset.meta.get("state_dim")
    if not isinstance(state_dim, int) or state_dim < 14:
        raise ProbeError(f"{dataset.root / 'meta.json'}: field 'state_dim': expected a Meta-World "
                         f"state vector (39; at least 14 for the probe targets), got {state_dim!r}")
    return dataset


def check_encoder(encoder, dataset) -> None:
    """The dataset's images must be the size the encoder reads."""
    want = [int(x) for x in encoder.image_size]
    got = list(dataset.meta.get("image_size", []))
    if got != want:
        raise ProbeError(f"{dataset.root / 'meta.json'}: field 'image_size': expected {want} "
                         f"(the encoder's image size), got {got}")


def _shard(dataset, i: int):
    from safetensors import safe_open

    path = dataset.root / dataset.shards[i]["file"]
    if not path.is_file():
        raise ProbeError(f"{path}: shard listed in meta.json is missing")
    f = safe_open(str(path), framework="numpy")
    for name in ("rgb", "cam_to_world", "state", "episode", "step"):
        if name not in f.keys():
            raise ProbeError(f"{path}: tensor {name!r} missing"
                             + (" (the probe targets come from Meta-World's state vector)"
                                if name == "state" else ""))
    return f, path


def episode_policies(meta: dict, episodes) -> dict[int, bool | None]:
    """Whether each episode followed the scripted expert throughout (``None``: unknown),
    from meta.json's ``policy`` as ``snerl collect`` writes it."""
    policy = meta.get("policy")
    if policy == "expert":
        return {int(e): True for e in episodes}
    if policy == "random":
        return {int(e): False for e in episodes}
    if policy == "mixed":  # even episodes expert, odd random
        return {int(e): int(e) % 2 == 0 for e in episodes}
    if policy == "expert-perturbed":  # episode 0 expert throughout, the others branch off
        return {int(e): int(e) == 0 for e in episodes}
    return {int(e): None for e in episodes}


def encode_dataset(encoder, dataset, *, batch: int = 32, grid: int = 4, progress: bool = True) -> dict:
    """Encode every scene, ``batch`` scenes at a time from the memory-mapped shards.

    Returns numpy arrays over all N scenes, in shard order: ``z`` [N, D], ``conv`` [N, V*C*P*P]
    (P = ``grid``), ``state`` [N, S], ``episode``, ``step`` and ``success`` [N].
    """
    dataset = open_dataset(dataset)
    check_encoder(encoder, dataset)
    out = {k: [] for k in ("z", "conv", "state", "episode", "step", "success")}
    bar = _progress(dataset.num_scenes, progress)
    try:
        for i in range(len(dataset)):
            f, path = _shard(dataset, i)
            rgb, poses = f.get_slice("rgb"), f.get_slice("cam_to_world")
            n = int(rgb.get_shape()[0])
            state = f.get_tensor("state")
            if state.ndim != 2 or state.shape[0] != n:
                raise ProbeError(f"{path}: tensor 'state': expected shape [{n}, S], got {list(state.shape)}")
            out["state"].append(state.astype(np.float32))
            out["episode"].append(f.get_tensor("episode").astype(np.int64))
            out["step"].append(f.get_tensor("step").astype(np.int64))
            out["success"].append(f.get_tensor("success").astype(bool) if "success" in f.keys()
                                  else np.zeros(n, bool))
            for a in range(0, n, batch):
                b = min(n, a + batch)
                images = np.ascontiguousarray(rgb[a:b])
                out["z"].append(encoder.encode(images, np.ascontiguousarray(poses[a:b], dtype=np.float32)))
                out["conv"].append(encoder.conv_features(images, grid))
                bar.update(b - a)
            del f
    finally:
        bar.close()
    return {k: np.concatenate(v) for k, v in out.items()}


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="scene", desc="probe: encode", disable=not enabled,
                file=sys.stderr, dynamic_ncols=True, mininterval=1.0, smoothing=0.1)


def split_episodes(episodes, heldout: int | None, seed: int, expert: dict | None = None,
                   success: dict | None = None) -> tuple[list[int], list[int]]:
    """(train, held-out) episode lists. ``heldout`` episodes (default ~20%, at least 1, at
    least one left to train on) drawn by ``seed``; when some episodes are expert
    (``expert[e]``), the held-out set contains one (preferably one that reached the goal,
    ``success[e]``), the training set too when there are two or more, and a held-out set of
    two or more episodes also contains a non-expert one when there is one."""
    eps = sorted(int(e) for e in set(np.asarray(episodes).tolist()))
    if len(eps) < 2:
        raise ProbeError(f"held-out split: the dataset has {len(eps)} episode(s), expected at "
                         "least 2 (one to train the probes on, one held out)")
    k = max(1, round(0.2 * len(eps))) if heldout is None else int(heldout)
    if not 1 <= k <= len(eps) - 1:
        raise ProbeError(f"--heldout-episodes: expected 1..{len(eps) - 1} (the dataset has "
                         f"{len(eps)} episodes), got {k}")
    order = [eps[i] for i in np.random.default_rng(seed).permutation(len(eps))]
    test, train = order[:k], order[k:]
    experts = [e for e in order if (expert or {}).get(e)]
    if experts:
        reached = success or {}

        def preferred(cands):  # an expert episode that reached the goal, else any
            return next((e for e in cands if reached.get(e)), cands[0])

        if not any(e in experts for e in test):  # swap an expert in for a non-expert
            pick = preferred([e for e in train if e in experts])
            train[train.index(pick)], test[-1] = test[-1], pick
        if len(experts) >= 2 and not any(e in experts for e in train):  # keep one to train on
            keep = preferred([e for e in test if e in experts])
            back = next(e for e in reversed(test) if e in experts and e != keep)
            test[test.index(back)], train[-1] = train[-1], back
        if len(test) >= 2 and all(e in experts for e in test):  # and a non-expert, when one exists
            other = next((e for e in train if e not in experts), None)
            if other is not None:
                keep = preferred(test)
                back = next(e for e in reversed(test) if e != keep)
                test[test.index(back)], train[train.index(other)] = other, back
    return sorted(train), sorted(test)


def repeated_episodes(state, episode, test_eps, train_eps, atol: float = 1e-6) -> list[tuple[int, int]]:
    """(held-out, training) episode pairs whose state sequences are the same (e.g. expert
    episodes from one initial state): such a held-out episode is not out-of-sample."""
    seqs = {int(e): state[episode == e] for e in list(test_eps) + list(train_eps)}
    pairs = []
    for a in test_eps:
        for b in train_eps:
            if seqs[a].shape == seqs[b].shape and np.allclose(seqs[a], seqs[b], rtol=0, atol=atol):
                pairs.append((int(a), int(b)))
                break
    return pairs


# ---------------------------------------------------------------------------------------
# The probe


def _size_label(s) -> str:
    return "all" if s == "all" else str(int(s))


def probe_arrays(features: dict, state: np.ndarray, episode: np.ndarray, *, heldout_episodes=None,
                 sizes=DEFAULT_SIZES, ridge=DEFAULT_RIDGE, seed: int = 0, folds: int = 5,
                 expert: dict | None = None, success: np.ndarray | None = None,
                 targets=TARGETS) -> dict:
    """Ridge probes of each representation in ``features`` ({name: [N, F]}) for the state
    ``targets`` (name, index into ``state`` [N, S]), trained on subsets of the training
    episodes' scenes, scored by held-out R^2. ``expert``: {episode: bool | None}; ``success``
    [N]: per scene (an episode reached the goal when any of its scenes has it).

    Returns the report (JSON-able except ``predictions``: held-out truth and predictions per
    representation at size ``all``, numpy arrays, for :func:`plot`).
    """
    state = np.asarray(state)
    episode = np.asarray(episode)
    n = len(state)
    ep_success = ({int(e): bool(np.asarray(success)[episode == e].any()) for e in np.unique(episode)}
                  if success is not None else {})
    train_eps, test_eps = split_episodes(episode, heldout_episodes, seed, expert, ep_success)
    tr_idx = np.flatnonzero(np.isin(episode, train_eps))
    te_idx = np.flatnonzero(np.isin(episode, test_eps))
    duplicates = repeated_episodes(state, episode, test_eps, train_eps)

    used, skipped = [], []
    for name, col in targets:
        if col >= state.shape[1]:
            skipped.append({"name": name, "index": col, "reason": f"state has {state.shape[1]} entries"})
            continue
        std = float(state[:, col].std())
        if std < CONSTANT_STD:
            skipped.append({"name": name, "index": col, "reason":
                            f"constant across the dataset ({float(state[0, col]):.4g}): R^2 undefined"})
        else:
            used.append({"name": name, "index": col, "std": std})
    if not used:
        raise ProbeError("state: every probe target is constant across the dataset")
    Y = state[:, [t["index"] for t in used]].astype(np.float64)

    rng = np.random.default_rng([int(seed), 1])
    perm = tr_idx[rng.permutation(len(tr_idx))]
    size_plan, size_notes = [], []
    for s in sizes:
        if s == "all" or int(s) >= len(tr_idx):
            if s != "all":
                size_notes.append(f"size {s}: only {len(tr_idx)} training scenes (see 'all')")
                continue
            size_plan.append(("all", perm))
        elif int(s) < 4:
            size_notes.append(f"size {s}: too few scenes to cross-validate (at least 4)")
        else:
            size_plan.append((_size_label(s), perm[:int(s)]))
    if not any(label == "all" for label, _ in size_plan):
        size_plan.append(("all", perm))

    ridge = [float(x) for x in ridge]
    r2, lam, cvs, predictions = {}, {}, {}, {}
    for rep, F in features.items():
        F = np.asarray(F)
        r2[rep], lam[rep] = {t["name"]: {} for t in used}, {t["name"]: {} for t in used}
        for label, idx in size_plan:
            idx = np.sort(idx)
            pred, best, cv = fit_predict(F[idx], Y[idx], episode[idx], F[te_idx], ridge, folds)
            cvs[label] = cv
            scores = r2_score(Y[te_idx], pred)
            for j, t in enumerate(used):
                r2[rep][t["name"]][label] = None if np.isnan(scores[j]) else float(scores[j])
                lam[rep][t["name"]][label] = float(best[j])
            if label == "all":
                predictions[rep] = {"truth": Y[te_idx], "pred": pred}

    heldout_expert = [e for e in test_eps if (expert or {}).get(e)]
    known = bool(expert) and any(v is not None for v in expert.values())
    return {
        "format": "snerl-probe", "version": 1, "seed": int(seed),
        "split": {"episodes": len(train_eps) + len(test_eps), "train_episodes": train_eps,
                  "heldout_episodes": test_eps, "train_scenes": int(len(tr_idx)),
                  "heldout_scenes": int(len(te_idx)), "scenes": int(n),
                  "expert_known": known,
                  "heldout_expert": len(heldout_expert) if known else None,
                  "heldout_expert_successful": (sum(bool(ep_success.get(e)) for e in heldout_expert)
                                                if known else None),
                  "train_expert": (sum(bool(expert.get(e)) for e in train_eps) if known else None),
                  "cv": cvs, "folds": int(folds),
                  "heldout_repeats_train": [{"heldout": a, "train": b} for a, b in duplicates]},
        "targets": used, "skipped_targets": skipped,
        "sizes": {label: int(len(idx)) for label, idx in size_plan}, "size_notes": size_notes,
        "ridge_grid": ridge,
        "r2": r2, "lambda": lam,
        "spread": {rep: spread(F) for rep, F in features.items()},
        "predictions": predictions,
    }


def probe(encoder, dataset, *, heldout_episodes=None, sizes=DEFAULT_SIZES, ridge=DEFAULT_RIDGE,
          seed: int = 0, grid: int = 4, batch: int = 32, folds: int = 5, progress: bool = False,
          checkpoint: str | None = None) -> dict:
    """Encode ``dataset`` with ``encoder`` (z and pooled conv features) and probe both:
    :func:`encode_dataset` then :func:`probe_arrays`, plus where everything came from."""
    ds = open_dataset(dataset)
    enc = encode_dataset(encoder, ds, batch=batch, grid=grid, progress=progress)
    report = probe_arrays({"z": enc["z"], "conv": enc["conv"]}, enc["state"], enc["episode"],
                          heldout_episodes=heldout_episodes, sizes=sizes, ridge=ridge, seed=seed,
                          folds=folds, expert=episode_policies(ds.meta, np.unique(enc["episode"])),
                          success=enc["success"])
    report.update({
        "dataset": str(ds.root.resolve()), "task": ds.meta.get("task"), "policy": ds.meta.get("policy"),
        "checkpoint": checkpoint if checkpoint is not None else json.loads(encoder.source_json).get("checkpoint", "random"),
        "encoder": {"source": json.loads(encoder.source_json), "config": json.loads(encoder.config_json)},
        "grid": int(grid),
        "features": {"z": int(enc["z"].shape[1]), "conv": int(enc["conv"].shape[1])},
    })
    return report


# ---------------------------------------------------------------------------------------
# Outputs


def to_json(report: dict) -> dict:
    """The report without its numpy predictions."""
    return {k: v for k, v in report.items() if k != "predictions"}


def plot(report: dict, path) -> Path:
    """Predicted vs truth on the held-out scenes at size ``all``: rows representations,
    columns targets, R^2 in each title. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    reps = list(report["predictions"])
    targets = [t["name"] for t in report["targets"]]
    fig, axes = plt.subplots(len(reps), len(targets), figsize=(2.2 * len(targets), 2.3 * len(reps)),
                             squeeze=False)
    for i, rep in enumerate(reps):
        truth, pred = report["predictions"][rep]["truth"], report["predictions"][rep]["pred"]
        for j, name in enumerate(targets):
            ax = axes[i][j]
            ax.scatter(truth[:, j], pred[:, j], s=4, alpha=0.5, linewidths=0)
            lo, hi = float(truth[:, j].min()), float(truth[:, j].max())
            ax.plot([lo, hi], [lo, hi], color="k", lw=0.8)
            score = report["r2"][rep][name].get("all")
            ax.set_title(f"{rep} {name}  R²={'n/a' if score is None else f'{score:.2f}'}", fontsize=8)
            ax.tick_params(labelsize=6)
            if i == len(reps) - 1:
                ax.set_xlabel("truth", fontsize=7)
            if j == 0:
                ax.set_ylabel("predicted", fontsize=7)
    fig.suptitle(f"held-out scenes ({report['split']['heldout_scenes']}), probes trained on "
                 f"{report['sizes']['all']} scenes", fontsize=9)
    from snerl.figures import save_figure

    return save_figure(fig, path)


def write_outputs(report: dict, out) -> tuple[Path, Path]:
    """``out/probe.json`` and ``out/probe.png``, each written atomically."""
    from snerl.store.io import atomic_write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "probe.json", to_json(report))
    return out / "probe.json", plot(report, out / "probe.png")


def format_table(report: dict) -> str:
    """A compact text table: held-out R^2 per representation and size, one column per target."""
    targets = [t["name"] for t in report["targets"]]
    w = max(7, *(len(t) for t in targets))
    s = report["split"]
    expert = ("" if not s.get("expert_known") else
              f", {s['heldout_expert']} expert ({s['heldout_expert_successful']} reached the goal)")
    lines = [f"held-out R^2: {s['episodes']} episodes, {len(s['train_episodes'])} train "
             f"({s['train_scenes']} scenes) / {len(s['heldout_episodes'])} held out "
             f"({s['heldout_scenes']} scenes{expert})",
             f"{'rep':<5} {'size':>8}  " + " ".join(f"{t:>{w}}" for t in targets)]
    for rep, per_target in report["r2"].items():
        for label in report["sizes"]:
            cells = []
            for t in targets:
                v = per_target[t].get(label)
                cells.append(f"{'n/a' if v is None else f'{v:.3f}':>{w}}")
            size = report["sizes"][label]
            size = f"all {size}" if label == "all" else str(size)
            lines.append(f"{rep:<5} {size:>8}  " + " ".join(cells))
    for rep, sp in report["spread"].items():
        ratio = "n/a" if sp["ratio"] is None else f"{sp['ratio']:.3g}"
        lines.append(f"spread {rep:<4} (dim {sp['dim']}): across-scene std {sp['across_scene_std']:.4g}, "
                     f"within std {sp['within_std']:.4g}, ratio {ratio}")
    for t in report["skipped_targets"]:
        lines.append(f"skipped {t['name']}: {t['reason']}")
    for d in s.get("heldout_repeats_train", []):
        lines.append(f"warning: held-out episode {d['heldout']} repeats training episode {d['train']}'s "
                     "states exactly (same start, same actions): its scenes are not out-of-sample")
    for note in report.get("size_notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


__all__ = ["probe", "probe_arrays", "encode_dataset", "load_encoder", "open_dataset", "split_episodes",
           "ridge_solve", "ridge_cv", "RidgePath", "fit_predict", "r2_score", "spread", "plot",
           "write_outputs", "format_table", "to_json", "episode_policies", "repeated_episodes", "ProbeError", "TARGETS"]
