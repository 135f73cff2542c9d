"""One schema for search results, written by the search CLI, the experiments and the benchmarks.

A ``SearchRecord`` is one search: its setting (gait, stone size, method, adjustment, heuristic
weights, the plant it was verified on, robust verification's plants and quorum, the kinematic
envelope, the network set and the fingerprint of the checkpoints it loaded), its outcome
(success, iterations, the first candidate's iteration, verification rollouts and calls, wall
time, contact error, the fraction of its plants the plan succeeded on, the stone plan) and
where it ran (device, commit). Records are rows of a CSV with the header ``FIELDS``;
``append`` writes one under an exclusive lock, so several processes may fill one file, and ``done_keys`` gives what a rerun skips (the resume key ``key``). A search that ran
twice (overlapping processes) counts once: ``unique`` keeps the first.

``plan_json`` is the plan file of one search (``schema`` ``mjxplan.plan/1``).

Files written before this schema (the experiments' CSVs with method labels like
``dyn+adjust`` and no plan or commit; the files written before plants, whose searches all
verified on the ideal plant, one plant, in the compact envelope; the files written before
network sets, whose searches used the networks trained on the ideal plant; the files written
before the first candidate's iteration, left empty there; the files written before the
networks' fingerprint, filled in from each row's commit) are converted by
``python -m mjxplan.records upgrade FILE.csv ...``.

Processes that wrote their own files (several hosts without a shared ``--out``) join them with
``python -m mjxplan.records merge OUT.csv IN.csv ...`` (``merge``: a row whose key ``OUT.csv``
holds already is skipped, so merging again adds nothing).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import fcntl
import functools
import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Iterable

import numpy as np

from mjxplan import terrain as terrain_lib

FIELDS = ("env_seed", "gait", "size_ratio", "stone_side_cm", "method", "adjust", "alpha",
          "beta", "plant", "plants", "plant_quorum", "kinematics", "networks", "networks_hash",
          "success",
          "iterations", "first_candidate_iteration",
          "verification_rollouts", "verification_calls", "wall_seconds", "contact_error_cm",
          "plant_success", "plan", "device", "commit")
#: The fields that identify a search setting and seed: a rerun skips a row's key.
KEY_FIELDS = ("env_seed", "gait", "size_ratio", "method", "adjust", "alpha", "beta", "plant",
              "plants", "plant_quorum", "kinematics", "networks", "networks_hash")
#: What the files of earlier schemas searched with (``upgrade`` fills it in): before plants,
#: the ideal plant, one plant, the compact envelope; before network sets, the networks
#: trained on the ideal plant.
_EARLIER = {"plant": "ideal", "plants": "1", "plant_quorum": "1", "kinematics": "compact",
            "networks": "ideal"}
PLAN_SCHEMA = "mjxplan.plan/1"
_BASE_SIDE = terrain_lib.TerrainConfig().base_side       # m, the side of a ratio-1 stone


def method_label(method: str, adjust: bool) -> str:
    """The figure's label of a pruning method with or without adjustment: "dyn+adjust"."""
    return method + ("+adjust" if adjust else "")


@dataclasses.dataclass(frozen=True)
class Setting:
    """A search setting, the part of a record that a run of many seeds shares.

    Attributes:
      gait: jump or trot.
      size_ratio: stone side / 0.14 m.
      method: kin or dyn (pruning).
      adjust: learned target adjustment in verification.
      alpha, beta: heuristic weights.
      plant: the plant candidates were verified on first (``PlannerConfig.plant``).
      plants, plant_quorum: robust verification: plants per candidate and how many must
        succeed.
      kinematics: the kinematic envelope's name (paper or compact).
      networks: the network set (``PlannerConfig.networks``).
      networks_hash: the content fingerprint of the checkpoints the search loads
        (``networks.fingerprint``; "" for none).
    """

    gait: str
    size_ratio: float
    method: str
    adjust: bool
    alpha: float = 0.0
    beta: float = 0.0
    plant: str = "nominal"
    plants: int = 1
    plant_quorum: int = 1
    kinematics: str = "compact"
    networks: str = "randomized"
    networks_hash: str = ""

    def key(self, env_seed: int | None) -> tuple[str, ...]:
        """The resume key of this setting on ``env_seed``."""
        return key(env_seed, *dataclasses.astuple(self))

    def fingerprinted(self) -> "Setting":
        """This setting with ``networks_hash`` the fingerprint of the checkpoints its search
        loads now (``networks.fingerprint``; a CheckpointError when one is missing)."""
        from mjxplan import networks as networks_lib
        return dataclasses.replace(self, networks_hash=networks_lib.fingerprint(
            self.gait, self.networks, self.method, self.adjust))

    def record(self, result, env_seed: int | None) -> "SearchRecord":
        """The record of a ``search.SearchResult`` of this setting on ``env_seed``."""
        return SearchRecord.from_result(result, env_seed, *dataclasses.astuple(self))

    def meta(self, env_seed: int | None) -> dict:
        """The setting and seed as a plan file's fields."""
        return {"env_seed": env_seed, **dataclasses.asdict(self)}


@dataclasses.dataclass(frozen=True)
class SearchRecord:
    """One search, as a CSV row.

    Attributes:
      env_seed: the terrain's seed (None for a terrain file).
      gait: jump or trot.
      size_ratio: stone side / 0.14 m.
      method: kin or dyn (pruning).
      adjust: learned target adjustment in verification.
      alpha, beta: heuristic weights.
      plant, plants, plant_quorum, kinematics, networks, networks_hash: see ``Setting``.
      success: a verified plan was found.
      iterations, verification_rollouts, verification_calls: the search's counts (a rollout
        is one candidate, whatever its number of plants).
      first_candidate_iteration: the iteration that produced the search's first candidate
        plan (None: none did, or a row of an earlier schema, which did not record it).
      wall_seconds: search time, compilation apart.
      contact_error_cm: mean contact error of the verified plan (NaN without one).
      plant_success: the fraction of its plants the verified plan succeeded on (NaN without
        one).
      plan: [T, 4] stone indices of the verified plan, or None.
      device: the JAX device kind (e.g. "cpu", "NVIDIA H100 80GB HBM3").
      commit: the git commit that ran it.
    """

    env_seed: int | None
    gait: str
    size_ratio: float
    method: str
    adjust: bool
    alpha: float
    beta: float
    success: bool
    iterations: int
    verification_rollouts: int
    verification_calls: int
    wall_seconds: float
    contact_error_cm: float
    plan: list | None = None
    device: str = ""
    commit: str = ""
    plant: str = "nominal"
    plants: int = 1
    plant_quorum: int = 1
    kinematics: str = "compact"
    plant_success: float = math.nan
    networks: str = "randomized"
    first_candidate_iteration: int | None = None
    networks_hash: str = ""

    @classmethod
    def from_result(cls, result, env_seed: int | None, gait: str, size_ratio: float,
                    method: str, adjust: bool, alpha: float, beta: float,
                    plant: str = "nominal", plants: int = 1, plant_quorum: int = 1,
                    kinematics: str = "compact", networks: str = "randomized",
                    networks_hash: str = "", device: str | None = None) -> "SearchRecord":
        """The record of a ``search.SearchResult``."""
        return cls(env_seed, gait, float(size_ratio), method, bool(adjust), float(alpha),
                   float(beta), bool(result.success), int(result.iterations),
                   int(result.verification_rollouts), int(result.verification_calls),
                   float(result.wall_seconds), 100.0 * float(result.contact_error),
                   None if result.plan is None else np.asarray(result.plan).tolist(),
                   device_kind() if device is None else device, commit(), plant, int(plants),
                   int(plant_quorum), kinematics,
                   float(getattr(result, "plant_success", math.nan)), networks,
                   getattr(result, "first_candidate_iteration", None), networks_hash)

    @property
    def label(self) -> str:
        """``method_label`` of this record."""
        return method_label(self.method, self.adjust)

    def row(self) -> list[str]:
        """The CSV row (``FIELDS`` order)."""
        err, frac = self.contact_error_cm, self.plant_success
        seed, gait, ratio, method, adjust, alpha, beta, plant, k, q, kin, nets, nh = self.key()
        return [seed, gait, ratio, f"{100 * self.size_ratio * _BASE_SIDE:.2f}", method,
                adjust, alpha, beta, plant, k, q, kin, nets, nh, str(int(self.success)),
                str(self.iterations),
                "" if self.first_candidate_iteration is None else str(self.first_candidate_iteration),
                str(self.verification_rollouts),
                str(self.verification_calls), f"{self.wall_seconds:.3f}",
                "" if math.isnan(err) else f"{err:.3f}",
                "" if math.isnan(frac) else f"{frac:.4f}",
                "" if self.plan is None else json.dumps(self.plan), self.device, self.commit]

    @classmethod
    def from_row(cls, row: dict[str, str]) -> "SearchRecord":
        """A record from a CSV row (``read``'s dicts)."""
        return cls(None if row["env_seed"] == "" else int(row["env_seed"]), row["gait"],
                   float(row["size_ratio"]), row["method"], row["adjust"] == "True",
                   float(row["alpha"]), float(row["beta"]), row["success"] == "1",
                   int(row["iterations"]), int(row["verification_rollouts"]),
                   int(row["verification_calls"]), float(row["wall_seconds"]),
                   float(row["contact_error_cm"]) if row["contact_error_cm"] else math.nan,
                   json.loads(row["plan"]) if row.get("plan") else None,
                   row.get("device", ""), row.get("commit", ""), row["plant"],
                   int(row["plants"]), int(row["plant_quorum"]), row["kinematics"],
                   float(row["plant_success"]) if row["plant_success"] else math.nan,
                   row["networks"],
                   int(row["first_candidate_iteration"]) if row["first_candidate_iteration"]
                   else None, row["networks_hash"])

    def key(self) -> tuple[str, ...]:
        """The resume key (``KEY_FIELDS`` as written)."""
        return key(self.env_seed, self.gait, self.size_ratio, self.method, self.adjust,
                   self.alpha, self.beta, self.plant, self.plants, self.plant_quorum,
                   self.kinematics, self.networks, self.networks_hash)


def key(env_seed: int | None, gait: str, size_ratio: float, method: str, adjust: bool,
        alpha: float, beta: float, plant: str = "nominal", plants: int = 1,
        plant_quorum: int = 1, kinematics: str = "compact",
        networks: str = "randomized", networks_hash: str = "") -> tuple[str, ...]:
    """The resume key of a search setting and seed, as its CSV row writes it."""
    return ("" if env_seed is None else str(env_seed), gait, f"{float(size_ratio):g}", method,
            str(bool(adjust)), f"{float(alpha):g}", f"{float(beta):g}", plant, str(int(plants)),
            str(int(plant_quorum)), kinematics, networks, networks_hash)


def key_of(row: dict[str, str]) -> tuple[str, ...]:
    """The resume key of a CSV row."""
    return tuple(row[f] for f in KEY_FIELDS)


def read(path: str | Path) -> list[dict[str, str]]:
    """The rows of a records CSV (none when it does not exist); a file of another schema is a
    one-line ValueError that names the upgrade command."""
    path = Path(path)
    if not path.exists():
        return []
    with path.open() as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is not None and tuple(reader.fieldnames) != FIELDS:
            raise ValueError(f"{path} is not a records CSV of this version; convert it with "
                             f"python -m mjxplan.records upgrade {path}")
        return list(reader)


def records(path: str | Path) -> list[SearchRecord]:
    """``read`` as ``SearchRecord``s."""
    return [SearchRecord.from_row(r) for r in read(path)]


def unique(rows: Iterable[dict[str, str]]) -> list[dict[str, str]]:
    """The rows with a key seen before dropped (a search run twice counts once)."""
    seen, out = set(), []
    for r in rows:
        k = key_of(r)
        if k not in seen:
            seen.add(k)
            out.append(r)
    return out


def done_keys(path: str | Path) -> set[tuple[str, ...]]:
    """The keys of the searches ``path`` already holds."""
    return {key_of(r) for r in read(path)}


def append_row(path: str | Path, fields: tuple[str, ...], row: list) -> None:
    """Appends one CSV row (and the header to a new file) under an exclusive lock, so several
    processes can fill the same file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            w = csv.writer(f)
            if f.seek(0, 2) == 0:
                w.writerow(fields)
            w.writerow(row)
            f.flush()
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def append(path: str | Path, record: SearchRecord) -> None:
    """Appends ``record`` to the records CSV ``path``."""
    append_row(path, FIELDS, record.row())


def plan_json(result, terrain_doc: dict, meta: dict) -> dict:
    """The plan file of one search: ``meta`` (setting), the outcome and the terrain's JSON."""
    return {"schema": PLAN_SCHEMA, **meta, "success": bool(result.success),
            "stones": None if result.plan is None else np.asarray(result.plan).tolist(),
            "footholds": None if result.footholds is None else
            np.round(np.asarray(result.footholds), 6).tolist(),
            "iterations": result.iterations,
            "first_candidate_iteration": getattr(result, "first_candidate_iteration", None),
            "verification_rollouts": result.verification_rollouts,
            "wall_seconds": result.wall_seconds,
            "contact_error_m": None if math.isnan(result.contact_error) else result.contact_error,
            "terrain": terrain_doc}


# --------------------------------------------------------------------------------------------
# Where it ran.


def device_kind() -> str:
    """The first JAX device's kind ("cpu", "NVIDIA H100 80GB HBM3")."""
    import jax
    return jax.devices()[0].device_kind


def machine() -> str:
    """'NVIDIA H100 80GB HBM3 (gpu, jax 0.11.2)' or '2-core CPU (model name, jax 0.10.2)'."""
    import jax
    dev = jax.devices()[0]
    if dev.platform != "cpu":
        return f"{dev.device_kind} ({dev.platform}, jax {jax.__version__})"
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()}-core CPU ({cpu}, jax {jax.__version__})"


@functools.cache
def commit() -> str:
    """The git commit of this source tree, read once per process (``MJXPLAN_COMMIT``
    overrides, for copies of the tree without .git); "+dirty" when tracked files changed."""
    if os.environ.get("MJXPLAN_COMMIT"):
        return os.environ["MJXPLAN_COMMIT"]
    root = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, check=True,
                             capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":!BENCHMARKS.md"],             # rows are not code
                               cwd=root, capture_output=True, text=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# --------------------------------------------------------------------------------------------
# Converting files of the earlier schemas.

#: The search CLI's earlier header, and the experiments'.
_CLI_V0 = ("env_seed", "gait", "size_ratio", "method", "adjust", "alpha", "beta", "success",
           "iterations", "verification_rollouts", "verification_calls", "wall_seconds",
           "contact_error_cm", "plan")
_SWEEP_V0 = ("gait", "size_ratio", "stone_side_cm", "method", "adjust", "alpha", "beta",
             "env_seed", "success", "iterations", "verification_rollouts", "verification_calls",
             "wall_seconds", "contact_error_cm", "device")
#: The schema before plants (every search verified on the ideal plant, compact envelope).
_RECORDS_V1 = ("env_seed", "gait", "size_ratio", "stone_side_cm", "method", "adjust", "alpha",
               "beta", "success", "iterations", "verification_rollouts", "verification_calls",
               "wall_seconds", "contact_error_cm", "plan", "device", "commit")
#: The schema before the networks' fingerprint (filled in from the row's commit, ``_hash_at``).
_RECORDS_V4 = tuple(f for f in FIELDS if f != "networks_hash")
#: The schema before the first candidate's iteration (not recorded: left empty).
_RECORDS_V3 = tuple(f for f in _RECORDS_V4 if f != "first_candidate_iteration")
#: The schema before network sets (every search used the networks trained on the ideal plant).
_RECORDS_V2 = tuple(f for f in _RECORDS_V3 if f != "networks")


def upgrade(path: str | Path) -> int:
    """Rewrites a CSV of an earlier schema in this one (method labels "dyn+adjust" become
    method "dyn" with adjust True; the setting fields added since get what those searches
    ran with: the ideal plant, one plant, the compact envelope, the networks trained on the
    ideal plant; the networks' fingerprint from the row's commit, ``_hash_at``; other missing
    fields empty); returns the rows converted (0 for a file already in this schema). A file of an
    unknown header is a one-line ValueError."""
    path = Path(path)
    with path.open() as f:
        reader = csv.DictReader(f)
        header = tuple(reader.fieldnames or ())
        rows = list(reader)
    if header == FIELDS:
        return 0
    if header not in (_CLI_V0, _SWEEP_V0, _RECORDS_V1, _RECORDS_V2, _RECORDS_V3, _RECORDS_V4):
        raise ValueError(f"{path}: unknown CSV header {','.join(header)}")
    out = []
    for r in rows:
        r = {**_EARLIER, **r}
        r["method"] = r["method"].split("+")[0]
        if "stone_side_cm" not in r:
            r["stone_side_cm"] = f"{100 * float(r['size_ratio']) * _BASE_SIDE:.2f}"
        r["networks_hash"] = _hash_at(r.get("commit", ""), r["gait"], r["networks"], r["method"],
                                      r["adjust"] == "True")
        out.append([r.get(f, "") for f in FIELDS])
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(FIELDS)
        w.writerows(out)
    tmp.replace(path)
    return len(out)


@functools.lru_cache(maxsize=None)
def _hash_at(commit_id: str, gait: str, networks: str, method: str, adjust: bool) -> str:
    """The networks' fingerprint (``networks.fingerprint``) of a search that ran at
    ``commit_id`` ("+dirty" read as the commit: uncommitted checkpoints cannot be known), from
    the checkpoint files that commit holds. Before the network sets (cfb3586) the shipped
    checkpoints, ``assets/checkpoints/GAIT``, were the set now called ``ideal``. A row without
    a commit (the files before the commit was recorded) gets its set's files as they are now,
    the networks its set is named for; a directory outside the repository, its files if it is
    there; otherwise (a commit git does not know, a checkpoint not in that commit) ""
    (unknown)."""
    from mjxplan import networks as networks_lib
    sha = commit_id.split("+")[0]
    if sha in ("", "unknown"):
        try:
            return networks_lib.fingerprint(gait, networks, method, adjust)
        except networks_lib.CheckpointError:
            return ""
    root = Path(__file__).resolve().parent.parent
    try:
        known = subprocess.run(["git", "cat-file", "-e", f"{sha}^{{commit}}"], cwd=root,
                               capture_output=True).returncode == 0
    except OSError:                                             # no git
        known = False
    files: list[tuple[str, bytes]] = []
    for kind in networks_lib.kinds_used(method, adjust):
        candidates = [networks_lib.default_checkpoint(gait, kind, networks).resolve()]
        if networks == "ideal":
            candidates.append(networks_lib.default_checkpoint(gait, kind, "randomized").resolve())
        if not candidates[0].is_relative_to(root):
            if not candidates[0].is_dir():
                return ""
            files += networks_lib.checkpoint_files(candidates[0], kind)
            continue
        got = known and next((g for g in (_git_files(root, sha, p, kind) for p in candidates)
                              if g), [])
        if not got:
            return ""
        files += got
    return networks_lib.digest(files)


def _git_files(root: Path, sha: str, path: Path, name: str) -> list[tuple[str, bytes]]:
    """The files under the resolved ``path`` (inside the repository ``root``) at commit
    ``sha``, as ``networks.digest``'s pairs named ``NAME/relative path`` (none: not in that
    commit)."""
    rel = path.relative_to(root).as_posix()
    listing = subprocess.run(["git", "ls-tree", "-r", "--name-only", sha, "--", rel], cwd=root,
                             capture_output=True, text=True)
    names = [n for n in listing.stdout.splitlines() if n.startswith(rel + "/")]
    return [(f"{name}/{n[len(rel) + 1:]}",
             subprocess.run(["git", "show", f"{sha}:{n}"], cwd=root, capture_output=True,
                            check=True).stdout) for n in names]


def merge(out: str | Path, inputs: Iterable[str | Path]) -> int:
    """Appends to the records CSV ``out`` (created if missing) every row of ``inputs``, in
    their order, whose resume key ``out`` and the rows before it do not hold; returns the rows
    added. A file of another schema is a one-line ValueError (``read``)."""
    seen = done_keys(out)
    rows = [r for name in inputs for r in read(name)]
    added = 0
    for r in rows:
        if key_of(r) not in seen:
            seen.add(key_of(r))
            append_row(out, FIELDS, [r[f] for f in FIELDS])
            added += 1
    return added


def main(argv: list[str] | None = None) -> int:
    """``python -m mjxplan.records upgrade FILE.csv ...``: converts result CSVs in place;
    ``python -m mjxplan.records merge OUT.csv IN.csv ...``: joins the rows of the IN files
    (one per process or host) into OUT, each search once."""
    p = argparse.ArgumentParser(prog="python -m mjxplan.records", description=main.__doc__)
    p.add_argument("command", choices=["upgrade", "merge"])
    p.add_argument("files", nargs="+")
    args = p.parse_args(argv)
    if args.command == "merge":
        missing = [f for f in args.files[1:] if not Path(f).exists()]
        try:
            if len(args.files) < 2:
                raise ValueError("merge needs OUT.csv and at least one IN.csv")
            if missing:
                raise ValueError(f"{missing[0]} does not exist")
            n = merge(args.files[0], args.files[1:])
        except (OSError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"{args.files[0]}: {n} rows added")
        return 0
    for name in args.files:
        try:
            n = upgrade(name)
        except (OSError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"{name}: {n} rows converted" if n else f"{name}: already in this schema")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
