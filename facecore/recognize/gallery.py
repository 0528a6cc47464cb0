"""Performer gallery: enrolment, view-based nearest-class distances, clip-level fusion, "unknown".

Enrolment keeps every sample's aligned patch (uint8), yaw, clip number and frame index, so that
the model can be re-learned when a performer is added. ``fit()`` learns, from the gallery alone:

1. the descriptor (LE codebook by k-means on the gallery patches; LBP needs no learning);
2. a :class:`~facecore.recognize.subspace.RegularisedLDA` on the descriptors (PCA, then LDA with a
   ridge on S_w, all components kept so distances are within-class Mahalanobis distances);
3. per performer, thresholds by **leave-one-chunk-out**: each performer's samples are cut into
   ``n_chunks`` runs of consecutive frames; each run in turn is left out, the subspace is re-fitted
   without it and the run's frames are matched against the rest of the gallery. ``clip_threshold``
   = ``margin`` x the largest left-out run's mean distance to its own performer; ``frame_threshold``
   = ``margin`` x the 95th percentile of the left-out frames' distances. Scores are distances
   divided by these thresholds, so 1.0 is the boundary of "unknown" for every performer.

Recognition of a probe (a :class:`~facecore.recognize.frames.SampleSet`): each frame's view is
binned by yaw (``"left"`` > ``view_deg``, ``"right"`` < ``-view_deg``, else ``"frontal"``); a
performer's distance is the nearest of its gallery samples of that view (all of its samples when it
has fewer than ``min_view_samples`` in that view). Per frame: the performer with the smallest score,
or "unknown" when that score exceeds 1 (frame threshold). Clip level: (a) **vote**: the most
frequent per-frame answer ("unknown" votes count; ties go to the smaller mean score);
(b) **mean distance**: per performer the mean over frames of its distance / clip threshold; the
smallest wins unless it exceeds 1, then "unknown".

Saved as a plain ``.npz`` (no pickle): the enrolment samples, the learned state (codebook, subspace,
projected gallery, thresholds) and a JSON ``meta`` string; a loaded gallery answers exactly as the
saved one, and enrolling more performers into it re-learns everything from the stored samples.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .align import normalise
from .descriptor import LEDescriptor, lbp_histograms
from .frames import RecognizeError, SampleSet
from .subspace import RegularisedLDA

__all__ = ["Gallery", "Recognition", "UNKNOWN", "VIEWS", "view_of", "FORMAT"]

FORMAT = "facecore.recognize.gallery/1"
VIEWS = ("frontal", "left", "right")
UNKNOWN = "unknown"


def _smooth(patch):
    import cv2

    return cv2.GaussianBlur(np.asarray(patch, dtype=np.float32), (0, 0), 0.7)


# what the LE descriptor sees (its ring vectors are unit-normalised, so contrast is already gone):
# "smooth" = Gaussian sigma 0.7 px on the aligned grey patch (default: per-frame accuracy 100 % on
# the sample segments vs 98.4 % with Tan-Triggs, which lost carphone's tilted-head frames 80-119)
PHOTOMETRIC = {"smooth": _smooth, "tan-triggs": normalise,
               "none": lambda p: np.asarray(p, dtype=np.float32)}


def view_of(yaw_deg, view_deg: float) -> np.ndarray:
    """View bin index per yaw (0 frontal, 1 left: yaw > view_deg, 2 right: yaw < -view_deg)."""
    y = np.asarray(yaw_deg, dtype=np.float64)
    v = np.zeros(y.shape, dtype=np.int64)
    v[y > view_deg] = 1
    v[y < -view_deg] = 2
    return v


@dataclass
class Recognition:
    performer: str                 # the mean-distance fusion's answer (or "unknown")
    score: float                   # its fused score (mean distance / clip threshold; > 1 = unknown)
    vote: str                      # the majority vote's answer
    vote_fraction: float           # fraction of frames that voted for it
    frames_used: int
    view_counts: dict              # view -> frames
    frame_answers: list            # per frame: performer or "unknown"
    frame_indices: list
    mean_scores: dict              # performer -> fused score
    frame_distances: np.ndarray = field(repr=False, default=None)  # (F, P) raw distances

    def to_json(self) -> dict:
        return {
            "performer": self.performer, "score": round(float(self.score), 4),
            "vote": self.vote, "vote_fraction": round(float(self.vote_fraction), 4),
            "frames_used": self.frames_used, "view_counts": self.view_counts,
            "mean_scores": {k: round(float(v), 4) for k, v in self.mean_scores.items()},
            "frames": [{"frame": int(i), "answer": a} for i, a in zip(self.frame_indices, self.frame_answers)],
        }


class Gallery:
    def __init__(self, descriptor: str = "le", n_codes: int = 32, grid=(8, 8), photometric: str = "smooth",
                 ridge: float = 0.01,
                 pca_dim: int = 10, views: bool = True, view_deg: float = 8.0,
                 min_view_samples: int = 5, n_chunks: int = 4, margin: float = 1.5, residual_weight: float = 0.0,
                 seed: int = 0):
        if descriptor not in ("le", "lbp"):
            raise ValueError(f"descriptor must be 'le' or 'lbp', got {descriptor!r}")
        if photometric not in PHOTOMETRIC:
            raise ValueError(f"photometric must be one of {sorted(PHOTOMETRIC)}, got {photometric!r}")
        self.config = dict(descriptor=descriptor, n_codes=int(n_codes), grid=[int(g) for g in grid],
                           photometric=photometric,
                           ridge=float(ridge), pca_dim=int(pca_dim), views=bool(views),
                           view_deg=float(view_deg), min_view_samples=int(min_view_samples),
                           n_chunks=int(n_chunks), margin=float(margin),
                           residual_weight=float(residual_weight), seed=int(seed))
        self.names: list[str] = []
        self.sources: list[str] = []          # clip paths, by clip number
        self._patches = np.zeros((0, 0, 0), np.uint8)
        self._label = np.zeros(0, np.int64)
        self._clip = np.zeros(0, np.int64)
        self._index = np.zeros(0, np.int64)
        self._yaw = np.zeros(0, np.float64)
        self._fitted = False

    # -- enrolment -------------------------------------------------------------------------
    def __len__(self):
        return len(self._label)

    def enrol(self, name: str, sample_sets) -> None:
        """Add the samples of one or more :class:`SampleSet` to performer ``name`` (refit needed)."""
        if isinstance(sample_sets, SampleSet):
            sample_sets = [sample_sets]
        if not name or name == UNKNOWN:
            raise ValueError(f"invalid performer name {name!r}")
        if name not in self.names:
            self.names.append(name)
        lab = self.names.index(name)
        for s in sample_sets:
            if not len(s):
                raise RecognizeError(f"{s.path}: no face samples to enrol")
            self.sources.append(str(s.path))
            c = len(self.sources) - 1
            p = s.patches
            self._patches = p if self._patches.size == 0 else np.concatenate([self._patches, p])
            self._label = np.concatenate([self._label, np.full(len(s), lab)])
            self._clip = np.concatenate([self._clip, np.full(len(s), c)])
            self._index = np.concatenate([self._index, s.indices])
            self._yaw = np.concatenate([self._yaw, s.yaws])
        self._fitted = False

    def counts(self) -> dict:
        return {n: int((self._label == i).sum()) for i, n in enumerate(self.names)}

    # -- learning ----------------------------------------------------------------------------
    def _features(self, patches) -> np.ndarray:
        cfg = self.config
        if cfg["descriptor"] == "lbp":
            return np.array([lbp_histograms(p, cfg["grid"]) for p in patches], dtype=np.float32)
        prep = PHOTOMETRIC[cfg["photometric"]]
        return np.array([self._le(prep(p)) for p in patches], dtype=np.float32)

    def _subspace(self, X, y):
        return RegularisedLDA(ridge=self.config["ridge"], n_components="all",
                              pca_dim=self.config["pca_dim"]).fit(X, y)

    def fit(self) -> "Gallery":
        cfg = self.config
        if len(self) == 0:
            raise RecognizeError("the gallery is empty: enrol at least one performer")
        if len(self) < 2 * cfg["n_chunks"]:
            raise RecognizeError(f"the gallery has {len(self)} samples; need at least {2 * cfg['n_chunks']}")
        if cfg["descriptor"] == "le":
            rng = np.random.default_rng(cfg["seed"])
            take = rng.choice(len(self), min(len(self), 120), replace=False)
            self._le = LEDescriptor(cfg["n_codes"], cfg["grid"]).fit(
                [PHOTOMETRIC[cfg["photometric"]](self._patches[i]) for i in np.sort(take)], seed=cfg["seed"])
        self._X = self._features(self._patches)
        self._lda = self._subspace(self._X, self._label)
        self._G = self._lda.transform(self._X, cfg["residual_weight"])
        self._view = view_of(self._yaw, cfg["view_deg"]) if cfg["views"] else np.zeros(len(self), np.int64)
        self._thresholds()
        self._fitted = True
        return self

    def _class_distances(self, Z, views, G, label, gview):
        """(F, P) distance of each probe row to each performer's nearest sample (view-based)."""
        F, P = len(Z), len(self.names)
        d = np.full((F, P), np.inf)
        full = np.sqrt(np.maximum(((Z[:, None, :] - G[None, :, :]) ** 2).sum(-1), 0.0))
        mvs = self.config["min_view_samples"]
        for c in range(P):
            in_c = label == c
            if not in_c.any():
                continue
            for v in np.unique(views):
                rows = views == v
                cols = in_c & (gview == v)
                if cols.sum() < mvs:
                    cols = in_c
                d[rows, c] = full[np.ix_(rows, cols)].min(axis=1)
        return d

    def _thresholds(self):
        cfg = self.config
        P = len(self.names)
        clip_t = np.zeros(P)
        frame_t = np.zeros(P)
        self._loo = {}
        for c in range(P):
            idx = np.flatnonzero(self._label == c)
            idx = idx[np.lexsort((self._index[idx], self._clip[idx]))]
            chunks = [ch for ch in np.array_split(idx, cfg["n_chunks"]) if len(ch)]
            if len(chunks) < 2:
                raise RecognizeError(f"performer {self.names[c]!r}: too few samples ({len(idx)}) to learn a threshold")
            means, frames = [], []
            for ch in chunks:
                keep = np.ones(len(self), bool)
                keep[ch] = False
                lda = self._subspace(self._X[keep], self._label[keep])
                G = lda.transform(self._X[keep], cfg["residual_weight"])
                Z = lda.transform(self._X[ch], cfg["residual_weight"])
                d = self._class_distances(Z, self._view[ch], G, self._label[keep], self._view[keep])
                means.append(float(d[:, c].mean()))
                frames.append(d[:, c])
            frames = np.concatenate(frames)
            clip_t[c] = cfg["margin"] * max(means)
            frame_t[c] = cfg["margin"] * float(np.percentile(frames, 95))
            self._loo[self.names[c]] = {"chunk_means": means, "frame_p95": float(np.percentile(frames, 95))}
        self.clip_threshold = clip_t
        self.frame_threshold = frame_t

    # -- recognition -------------------------------------------------------------------------
    def distances(self, probe: SampleSet) -> tuple[np.ndarray, np.ndarray]:
        """((F, P) nearest-sample distances, (F,) view bins) of a probe's frames."""
        if not self._fitted:
            self.fit()
        if not len(probe):
            raise RecognizeError(f"{probe.path}: no face samples")
        Z = self._lda.transform(self._features(probe.patches), self.config["residual_weight"])
        views = view_of(probe.yaws, self.config["view_deg"]) if self.config["views"] \
            else np.zeros(len(probe), np.int64)
        return self._class_distances(Z, views, self._G, self._label, self._view), views

    def recognise(self, probe: SampleSet) -> Recognition:
        d, views = self.distances(probe)
        names = self.names
        fs = d / self.frame_threshold[None, :]
        best = fs.argmin(axis=1)
        answers = [names[b] if fs[i, b] <= 1.0 else UNKNOWN for i, b in enumerate(best)]
        mean_scores = d.mean(axis=0) / self.clip_threshold
        c = int(mean_scores.argmin())
        performer = names[c] if mean_scores[c] <= 1.0 else UNKNOWN
        # vote: most frequent answer, ties -> smaller mean score (unknown counts as +inf)
        tally = {}
        for a in answers:
            tally[a] = tally.get(a, 0) + 1
        key = lambda a: (-tally[a], mean_scores[names.index(a)] if a != UNKNOWN else np.inf)  # noqa: E731
        vote = sorted(tally, key=key)[0]
        return Recognition(
            performer=performer, score=float(mean_scores[c]), vote=vote,
            vote_fraction=tally[vote] / len(answers), frames_used=len(answers),
            view_counts={VIEWS[v]: int((views == v).sum()) for v in range(3)},
            frame_answers=answers, frame_indices=probe.indices.tolist(),
            mean_scores={n: float(s) for n, s in zip(names, mean_scores)}, frame_distances=d)

    # -- files -------------------------------------------------------------------------------
    def save(self, path) -> Path:
        if len(self) == 0:
            raise RecognizeError("refusing to save an empty gallery")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not self._fitted:
            self.fit()
        meta = {"format": FORMAT, "config": self.config, "names": self.names, "sources": self.sources,
                "loo": self._loo}
        learned = {"lda_mean": self._lda.mean, "lda_W": self._lda.W, "lda_P": self._lda.P,
                   "lda_rho": np.array(self._lda.rho), "lda_eigvals": self._lda.eigvals,
                   "G": self._G, "view": self._view, "clip_threshold": self.clip_threshold,
                   "frame_threshold": self.frame_threshold}
        if self.config["descriptor"] == "le":
            learned["le_centres"] = self._le.centres
        with open(path, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(json.dumps(meta)), patches=self._patches,
                                label=self._label, clip=self._clip, index=self._index, yaw=self._yaw,
                                **learned)
        return path

    @classmethod
    def load(cls, path) -> "Gallery":
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such gallery file")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in z.files if k != "meta"}
        except (ValueError, KeyError, OSError) as exc:
            raise RecognizeError(f"{path}: not a facecore gallery ({exc})") from exc
        if meta.get("format") != FORMAT:
            raise RecognizeError(f"{path}: not a facecore gallery (format {meta.get('format')!r})")
        g = cls(**meta["config"])
        g.names = list(meta["names"])
        g.sources = list(meta["sources"])
        g._patches, g._label, g._clip = arrays["patches"], arrays["label"].astype(np.int64), arrays["clip"]
        g._index, g._yaw = arrays["index"], arrays["yaw"]
        # the learned state, so loading needs no re-fit and answers exactly as before saving
        cfg = g.config
        if cfg["descriptor"] == "le":
            g._le = LEDescriptor(cfg["n_codes"], cfg["grid"], centres=arrays["le_centres"])
        lda = RegularisedLDA(ridge=cfg["ridge"], n_components="all", pca_dim=cfg["pca_dim"])
        lda.mean, lda.W, lda.P = arrays["lda_mean"], arrays["lda_W"], arrays["lda_P"]
        lda.rho, lda.eigvals = float(arrays["lda_rho"]), arrays["lda_eigvals"]
        g._lda, g._G, g._view = lda, arrays["G"], arrays["view"]
        g.clip_threshold, g.frame_threshold = arrays["clip_threshold"], arrays["frame_threshold"]
        g._loo = meta.get("loo", {})
        g._fitted = True
        return g
