"""Learning the bundles of every skill in a set of recordings (``skillcell skill learn``)."""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from skillcell.demonstrations import read_demonstrations, read_meta
from skillcell.errors import SkillcellError
from skillcell.skills.bundle import SkillBundle, learn_skill


def recording_provenance(path: Path) -> dict:
    """What a bundle records about a recording it was learned from."""
    meta = read_meta(path)
    return {"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "cell": meta["cell"],
            "format_version": meta["format_version"], "seed": meta["meta"].get("seed")}


def learn_recordings(recordings: Sequence[str | Path], out: str | Path, *,
                     skills: Sequence[str] | None = None, ee_symmetry: int = 1, seed: int = 0,
                     precondition_components: Mapping[str, int] | None = None,
                     progress: Callable[[SkillBundle, Path], None] | None = None) -> list[Path]:
    """Learn a bundle for every skill demonstrated in ``recordings`` (all of one cell), or only
    ``skills``, and write each to ``out/<skill>/``; ``progress(bundle, path)`` after each.
    ``precondition_components``: skill -> its precondition's components, where the cell config
    gives them (:meth:`~skillcell.config.Cell.precondition_components`)."""
    paths = [Path(p) for p in recordings]
    if not paths:
        raise SkillcellError("no recordings given")
    provenance = [recording_provenance(p) for p in paths]
    cells = sorted({r["cell"] for r in provenance})
    if len(cells) > 1:
        raise SkillcellError(f"the recordings are of different cells ({', '.join(cells)}); learn each "
                             "cell's skills into its own directory")
    demos = [d for p in paths for d in read_demonstrations(p)]
    found = list(dict.fromkeys(d.skill for d in demos))
    wanted = list(skills) if skills else found
    unknown = [s for s in wanted if s not in found]
    if unknown:
        raise SkillcellError(f"no demonstrations of {', '.join(unknown)} in {', '.join(map(str, paths))} "
                             f"(demonstrated: {', '.join(found)})")
    written = []
    for name in wanted:
        bundle = learn_skill([d for d in demos if d.skill == name], recordings=provenance,
                             ee_symmetry=ee_symmetry, seed=seed,
                             precondition_components=(precondition_components or {}).get(name))
        path = bundle.save(Path(out) / name)
        written.append(path)
        if progress is not None:
            progress(bundle, path)
    return written
