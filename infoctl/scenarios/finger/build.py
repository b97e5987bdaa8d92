"""The finger's artefacts, built from the MuJoCo plant (``scripts/build_finger.py`` runs :func:`main`): ``models/finger.xml`` and ``models/finger_data.npz``.

Usage::

    .venv/bin/python scripts/build_finger.py --out models/finger_data.npz --seed 0
    .venv/bin/python scripts/build_finger.py --all .     # every shipped artefact, in place
    .venv/bin/python scripts/build_finger.py --check .   # rebuild in memory and compare (exit 1: differs)

Steps (every random draw from ``--seed``): write the MJCF; run random exploratory trajectories
(piecewise-constant inputs, ``T = 100`` from ``x0``) free and on each object; record limit-to-limit excitation (free
motion and in contact with each object), fit the NARX models on the first 75 % of each record plus the even random
trajectories (choosing the size and
ridge weight by free-run validation inside it, ``select_narx``) and evaluate on the rest; run random exploratory trajectories (``T = 100`` from ``x0``) on each object,
embed their descriptors on the object manifold (fitted on the even trajectories, the odd ones are
held out for the separation check), and draw the GP training set: 100 samples per object out of all
recorded samples, every second one mirrored in y (``mirror_training_set``). Keys of the npz are listed in ``KEYS``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from infoctl.scenarios.finger.manifold import descriptor, fit_manifold, most_similar_pair
from infoctl.scenarios.finger.plant import (
    DEFAULT_XML,
    NOISE_STD,
    OBJECT_SETS,
    X0,
    FingerPlant,
    finger_xml,
    random_inputs,
)
from infoctl.scenarios.finger.sysid import evaluate_fit, record_excitation, select_finger_narx, split_record

__all__ = [
    "KEYS",
    "SHIPPED",
    "CHECK_ATOL",
    "build",
    "compare_artefacts",
    "main",
    "mirror_training_set",
    "separation",
]

#: Every shipped artefact: its object set and build settings (``--all`` rebuilds each from seed 0).
#: finger10 uses fewer trajectories and less excitation per object and 60 GP samples per object
#: (N = 600), chosen to keep the build and the GP fit short (the build took about 4 min of CPU),
#: and a 3-D theta (``dtheta``: the three leading discriminant directions; two do not separate
#: the three ridged cups, docs/method.md "Ten objects").
SHIPPED: dict[str, dict] = {
    "models/finger_data.npz": {
        "objects": "finger",
        "seed": 0,
        "free_s": 120.0,
        "contact_s": 40.0,
        "n_traj": 100,
        "n_per_obj": 100,
    },
    "models/finger10_data.npz": {
        "objects": "finger10",
        "seed": 0,
        "free_s": 120.0,
        "contact_s": 20.0,
        "n_traj": 50,
        "n_per_obj": 60,
        "dtheta": 3,
    },
}

KEYS = (
    "X (N, 4) GP training states; Theta (N, dtheta); Y (N, 3) noisy features; obj_index (N,)",
    "names (L,); thetas (L, dtheta); most_similar (2,); seed; mujoco_version; noise_std (3,)",
    "narx_FFJ3_* / narx_FFJ4_* NARX parameters; fit_report (json str); feature_stats (json str)",
    "manifold_mean, manifold_scale (6,), manifold_W (6, dtheta), manifold_shift (dtheta,), manifold_factor",
    "traj_embed (n, dtheta) held-out per-trajectory embeddings, traj_label (n,)",
    "build_args (json str: objects, seed, free_s, contact_s, n_traj, n_per_obj, T, dtheta (absent: 2); "
    "absent in the first artefact)",
    "separation (json str, see separation(); absent in the first artefact)",
)


def separation(Z: np.ndarray, lab: np.ndarray, thetas: np.ndarray, names) -> dict:
    """How well the manifold separates the objects on held-out trajectories ``Z`` (n, dtheta), ``lab`` (n,):
    the fraction classified by the nearest object parameter (overall and per object), and the
    closest pair's distance over the sum of their RMS within-object spreads (> 1: separated)."""
    L = len(names)
    mus = np.stack([Z[lab == i].mean(0) for i in range(L)])
    spread = np.array([np.sqrt(np.mean(np.sum((Z[lab == i] - mus[i]) ** 2, 1))) for i in range(L)])
    pred = np.argmin(np.linalg.norm(Z[:, None] - thetas[None], axis=-1), axis=1)
    ratio, pair = np.inf, ("", "")
    for i in range(L):
        for j in range(i + 1, L):
            r = float(np.linalg.norm(mus[i] - mus[j]) / (spread[i] + spread[j]))
            if r < ratio:
                ratio, pair = r, (names[i], names[j])
    return {
        "nearest_accuracy": float(np.mean(pred == lab)),
        "per_object_accuracy": {names[i]: float(np.mean(pred[lab == i] == i)) for i in range(L)},
        "closest_pair": list(pair),
        "closest_pair_ratio": ratio,
    }


def mirror_training_set(
    X: np.ndarray, Y: np.ndarray, lab: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The drawn GP training samples ``X`` (N, 4), ``Y`` (N, 3), ``lab`` (N,) with every second
    sample of each object mirrored, ``(q4, qdot4) -> (-q4, -qdot4)`` (``Y`` unchanged).

    The plant is exactly symmetric under y -> -y (the finger, the objects and the ridges, which
    sit at k * pitch for k = -n..n): mirroring leaves P, K, R unchanged (checked: constant
    u = [0.2, +-0.3] gives identical features), so a mirrored sample is a valid measurement of the
    plant. A finite random draw is not symmetric (seed 0: the bumpy cup's mean R is 0.17 rubbing
    towards +y and 0.30 towards -y), and the GP turns that into an MI that prefers one rubbing
    direction. Mirroring every second sample makes each direction's samples a mix of both draws.
    Mirrored *copies* would make the set exactly symmetric but repeat each noise realisation, and
    the GP then fits the noise away (seen: K's noise std at its floor, 0.001).
    """
    flip = np.zeros(len(lab), bool)
    for i in np.unique(lab):
        flip[np.flatnonzero(lab == i)[1::2]] = True
    X = X.copy()
    X[flip] *= np.array([1.0, 1.0, -1.0, -1.0])
    return X, Y.copy(), lab.copy()


def build(
    seed: int,
    free_s: float,
    contact_s: float,
    n_traj: int,
    n_per_obj: int,
    T: int = 100,
    objects: str = "finger",
    dtheta: int = 2,
) -> dict:
    """The artefact's arrays (``KEYS``) for the object set ``OBJECT_SETS[objects]``, theta of
    dimension ``dtheta``."""
    rng = np.random.default_rng(seed)
    names = OBJECT_SETS[objects]
    t0 = time.time()
    rand_recs = []
    # planner-like records (constant inputs held from x0) with the object removed, for the NARX
    free_plant = FingerPlant(None)
    for _ in range(n_traj):
        us = random_inputs(T, rng)
        xs, _, _ = free_plant.execute(lambda t, x, us=us: us[t], X0, T, None)
        rand_recs.append({"xs": xs, "us": us})
    X, Y, lab, Phi, plab = [], [], [], [], []
    for i, o in enumerate(names):
        plant = FingerPlant(o)
        for _ in range(n_traj):
            us = random_inputs(T, rng)
            xs, _, ys = plant.execute(lambda t, x, us=us: us[t], X0, T, rng)
            X.append(xs)
            Y.append(ys)
            lab.append(np.full(T + 1, i))
            Phi.append(descriptor(xs, ys))
            rand_recs.append({"xs": xs, "us": us})
            plab.append(i)
    recs = [record_excitation(None, free_s, rng)]
    recs += [record_excitation(o, contact_s, rng) for o in names]
    fit_recs, test_recs = zip(*[split_record(r, 0.75) for r in recs], strict=True)
    # limit-to-limit switching ties u to q (u = limit - q); the random-input trajectories fill the
    # planner's region (u held, q anywhere): even ones are fitted, odd ones held out
    fit_recs = list(fit_recs) + rand_recs[0::2]
    rand_test = rand_recs[1::2]
    narx, selection = select_finger_narx(fit_recs, seed=seed)
    report = {
        "all": evaluate_fit(narx, test_recs, horizon=T),
        "free": evaluate_fit(narx, test_recs[:1], horizon=T),
        "contact": evaluate_fit(narx, test_recs[1:], horizon=T),
        "random_free": evaluate_fit(narx, rand_test[: n_traj // 2], horizon=T),
        "random_contact": evaluate_fit(narx, rand_test[n_traj // 2 :], horizon=T),
        "n_fit_samples": int(sum(r["us"].shape[0] for r in fit_recs)),
        "selection": selection,
    }
    print(f"sysid done in {time.time() - t0:.1f} s")

    X, Y, lab = np.concatenate(X), np.concatenate(Y), np.concatenate(lab)
    Phi, plab = np.array(Phi), np.array(plab)
    train = np.arange(len(plab)) % 2 == 0
    man = fit_manifold(Phi[train], plab[train], names, dim=dtheta)
    a, b, dist = most_similar_pair(man.thetas, names)
    Z = man.embed(Phi[~train])
    print(f"tactile data done in {time.time() - t0:.1f} s ({len(X)} samples)")

    picks = [rng.choice(np.flatnonzero(lab == i), n_per_obj, replace=False) for i in range(len(names))]
    pick = np.concatenate(picks)
    stats = {}
    for i, o in enumerate(names):
        Yi = Y[lab == i]
        c = Yi[:, 0] > 0.1
        stats[o] = {
            "contact_fraction": float(c.mean()),
            "mean_in_contact": Yi[c].mean(axis=0).round(4).tolist(),
            "std_in_contact": Yi[c].std(axis=0).round(4).tolist(),
            "max": Yi.max(axis=0).round(4).tolist(),
        }
    stats["state_min"] = X.min(axis=0).round(4).tolist()
    stats["state_max"] = X.max(axis=0).round(4).tolist()
    Xg, Yg, lg = mirror_training_set(X[pick], Y[pick], lab[pick])
    out = {
        "X": Xg,
        "Theta": man.thetas[lg],
        "Y": Yg,
        "obj_index": lg,
        "names": np.array(names),
        "thetas": man.thetas,
        "most_similar": np.array([a, b]),
        "seed": np.array(seed),
        "mujoco_version": np.array(mujoco.__version__),
        "noise_std": np.array(NOISE_STD),
        "fit_report": np.array(json.dumps(report)),
        "feature_stats": np.array(json.dumps(stats)),
        "manifold_mean": man.mean,
        "manifold_scale": man.scale,
        "manifold_W": man.W,
        "manifold_shift": man.shift,
        "manifold_factor": np.array(man.factor),
        "traj_embed": Z,
        "traj_label": plab[~train],
        "build_args": np.array(
            json.dumps(
                {"objects": objects, "seed": seed, "free_s": free_s, "contact_s": contact_s}
                | {"n_traj": n_traj, "n_per_obj": n_per_obj, "T": T, "dtheta": dtheta}
            )
        ),
        "separation": np.array(json.dumps(separation(Z, plab[~train], man.thetas, names))),
    }
    out.update(narx.to_arrays())
    return out


#: ``--check``'s tolerance on floating-point arrays. MuJoCo is deterministic for one build on one
#: platform (the last full rebuilds were byte-identical); across MuJoCo versions or platforms its
#: contact solver may differ at round-off level, which the NARX fit and the manifold amplify.
CHECK_ATOL = 1e-9


def compare_artefacts(shipped: dict, rebuilt: dict, atol: float = CHECK_ATOL) -> list[str]:
    """The keys of the shipped artefact whose rebuilt arrays differ: floating-point arrays by more
    than ``atol`` (absolute), the others (integers, names, JSON strings) at all; an empty list
    when they agree. Keys only the rebuild has (``build_args`` and ``separation`` are absent in
    the first artefact) are not compared."""
    bad = []
    for k in sorted(shipped):
        a = np.asarray(shipped[k])
        if k not in rebuilt:
            bad.append(f"{k}: missing in the rebuild")
            continue
        b = np.asarray(rebuilt[k])
        if a.shape != b.shape:
            bad.append(f"{k}: shape {a.shape} shipped, {b.shape} rebuilt")
        elif a.dtype.kind == "f":
            err = float(np.max(np.abs(a - b))) if a.size else 0.0
            if not err <= atol:
                bad.append(f"{k}: max |shipped - rebuilt| = {err:.3g} > {atol:g}")
        elif k == "fit_report" or k == "separation" or k == "feature_stats":
            if not _json_close(json.loads(str(a)), json.loads(str(b)), atol):
                bad.append(f"{k}: differs")
        elif not np.array_equal(a, b):
            bad.append(f"{k}: differs")
    return bad


def _json_close(a, b, atol: float) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_json_close(a[k], b[k], atol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_json_close(x, y, atol) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        return a == b or abs(a - b) <= atol
    return a == b


def _build_shipped(kw: dict) -> dict:
    return build(
        kw["seed"],
        kw["free_s"],
        kw["contact_s"],
        kw["n_traj"],
        kw["n_per_obj"],
        objects=kw["objects"],
        dtheta=kw.get("dtheta", 2),
    )


def _write(out_path: Path, out: dict) -> None:
    np.savez_compressed(out_path, **out)
    rep = json.loads(str(out["fit_report"]))
    print(
        json.dumps(
            {
                k: {m: round(v, 2) for m, v in d.items()}
                for k, d in rep.items()
                if isinstance(d, dict) and k != "selection"
            },
            indent=1,
        )
    )
    print("selection:", rep["selection"])
    print("thetas:", {n: out["thetas"][i].round(3).tolist() for i, n in enumerate(out["names"])})
    print("most similar:", out["most_similar"].tolist())
    print("separation:", str(out["separation"]))
    print(json.loads(str(out["feature_stats"])))
    print(f"wrote {out_path} ({out_path.stat().st_size / 1024:.0f} kB)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("models/finger_data.npz"))
    ap.add_argument("--xml", type=Path, default=DEFAULT_XML)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objects", choices=tuple(OBJECT_SETS), default="finger", help="object set")
    ap.add_argument("--free-s", type=float, default=120.0, help="seconds of free-motion excitation")
    ap.add_argument("--contact-s", type=float, default=40.0, help="seconds of excitation per object")
    ap.add_argument("--n-traj", type=int, default=100, help="random trajectories per object")
    ap.add_argument("--n-per-obj", type=int, default=100, help="GP training samples per object")
    ap.add_argument(
        "--dtheta", type=int, default=2, help="dimension of theta (leading discriminant directions)"
    )
    ap.add_argument(
        "--all",
        type=Path,
        metavar="DIR",
        help="rebuild every shipped artefact (SHIPPED) with its own settings into DIR (the repository "
        "root to regenerate them in place); the other options are ignored",
    )
    ap.add_argument(
        "--check",
        type=Path,
        metavar="ROOT",
        help="rebuild every shipped artefact (SHIPPED) in memory and compare it with the one under "
        f"ROOT (the repository root), floats to {CHECK_ATOL:g} (CHECK_ATOL), and the MJCF text; "
        "exit 1 when one differs; nothing is written",
    )
    args = ap.parse_args(argv)
    if args.check is not None:
        try:
            xml = (args.check / "models" / "finger.xml").read_text()
            shipped_all = {}
            for rel in SHIPPED:
                with np.load(args.check / rel, allow_pickle=False) as z:
                    shipped_all[rel] = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            print(f"error: --check {args.check}: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        bad = [] if xml == finger_xml() else ["models/finger.xml"]
        for rel, kw in SHIPPED.items():
            shipped = shipped_all[rel]
            diff = compare_artefacts(shipped, _build_shipped(kw))
            print(f"{rel}: {'agrees with the rebuild' if not diff else 'DIFFERS: ' + '; '.join(diff)}")
            bad += diff
        print("finger.xml:", "differs" if "models/finger.xml" in bad else "agrees")
        raise SystemExit(1 if bad else 0)
    args.xml.write_text(finger_xml())
    if args.all is not None:
        for rel, kw in SHIPPED.items():
            dest = args.all / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            _write(dest, _build_shipped(kw))
        return
    out = build(
        args.seed,
        args.free_s,
        args.contact_s,
        args.n_traj,
        args.n_per_obj,
        objects=args.objects,
        dtheta=args.dtheta,
    )
    _write(args.out, out)
