"""Wording families: the many ways a person says one command, for training-time language augmentation.

A family belongs to one command the demonstrations carry (the canonical description, on
/rvt/command and in each action's `command`). It holds that command's templates (the canonical
wording first, then the scene's other descriptions from /sim/episode, then any a user supplies)
and, drawn per sample, rewrites of a template: synonyms for verbs, objects, colours and positions,
a changed word order, a polite frame, capitals and end punctuation. The draw is a pure function of
the numpy Generator it is given, so a training batch stays a function of (seed, step).

Users add wordings for their own tasks in a YAML file (`--wordings FILE`, or `wordings.yaml` at the
top of a data folder): a mapping from a command the bags carry to a list of other wordings.

The held-out wordings evaluation uses live in rvt_ros.learning.evaluate.held_out and are written
independently of this generator; nothing here reads them.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

WORDINGS_FILE = "wordings.yaml"  # the name looked for at the top of a data folder
WORDING_MODES = ("canonical", "templates", "generated")
WORDING_EXAMPLES = 12  # wordings per command a checkpoint records (rvt_ros.policy.grounding compares with them)

# Whole-word (or phrase) substitutions, each an alternative a person would use for the same thing.
# Meaning-preserving only: a colour keeps its own name (lime and green are different blocks here).
SYNONYMS: dict[str, tuple[str, ...]] = {
    "put": ("place", "set"),
    "place": ("put", "set"),
    "stack": ("pile up",),
    "block": ("cube",),
    "blocks": ("cubes",),
    "cube": ("block",),
    "cubes": ("blocks",),
    "item": ("object", "thing"),
    "drawer": ("cabinet drawer",),
    "middle": ("centre", "center"),
    "turn": ("rotate", "twist"),
    "tap": ("faucet",),
    "anticlockwise": ("counterclockwise", "counter-clockwise"),
    "push": ("press",),
    "press": ("push",),
    "button": ("switch",),
    "slide": ("push",),
    "target": ("goal",),
    "tray": ("bin",),
    "hole": ("slot",),
    "peg": ("pin",),
    "gray": ("grey",),
    "grey": ("gray",),
}
PREFIXES = ("please ", "could you ", "can you ", "now ", "go ahead and ", "i want you to ", "your task: ")
SUFFIXES = (" please", " now", ", thanks", " for me")
ENDINGS = (".", "!")

_SYNONYM_PATTERN = re.compile(r"\b(" + "|".join(sorted(map(re.escape, SYNONYMS), key=len, reverse=True)) + r")\b")
_THEN = re.compile(r"^(.+?), then (.+)$")


@dataclass
class WordingConfig:
    """How training picks a command's words. canonical: the words the bags carry (as before
    families); templates: one of the family's templates; generated: a template, rewritten."""

    mode: str = "generated"
    canonical_p: float = 0.0  # chance a sample keeps the bags' own words (templates, generated)
    synonym_p: float = 0.5  # chance to replace each word that has synonyms
    frame_p: float = 0.3  # chance of a polite prefix or suffix
    order_p: float = 0.3  # chance to move a clause ("X, then Y" -> "first X, then Y")
    surface_p: float = 0.3  # chance of a capital first letter and an end mark

    def __post_init__(self):
        if self.mode not in WORDING_MODES:
            raise ValueError(f"wordings mode must be one of {WORDING_MODES}, got {self.mode!r}")
        for name in ("canonical_p", "synonym_p", "frame_p", "order_p", "surface_p"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


def rewrite(template: str, rng: np.random.Generator, config: WordingConfig = WordingConfig()) -> str:
    """One generated wording of `template` (lower case in, any case out)."""
    text = template.strip().lower()
    text = _SYNONYM_PATTERN.sub(lambda m: _maybe_synonym(m.group(1), rng, config.synonym_p), text)
    if rng.random() < config.order_p:
        text = _reorder(text, rng)
    if rng.random() < config.frame_p:
        text = PREFIXES[rng.integers(len(PREFIXES))] + text if rng.random() < 0.5 else text + SUFFIXES[rng.integers(len(SUFFIXES))]
    if rng.random() < config.surface_p:
        text = text[:1].upper() + text[1:] + ENDINGS[rng.integers(len(ENDINGS))]
    return text


def _maybe_synonym(word: str, rng, p: float) -> str:
    if rng.random() >= p:
        return word
    options = SYNONYMS[word]
    return options[rng.integers(len(options))]


def _reorder(text: str, rng) -> str:
    """A changed word order that keeps the meaning: sequences get "first ... then" or "and then"."""
    m = _THEN.match(text)
    if m:
        return f"first {m.group(1)}, then {m.group(2)}" if rng.random() < 0.5 else f"{m.group(1)} and then {m.group(2)}"
    return f"{text} with the robot arm" if rng.random() < 0.5 else f"using the gripper, {text}"


@dataclass
class WordingFamilies:
    """{command: templates}: each command the data carries with its templates, canonical first."""

    templates: dict[str, list[str]] = field(default_factory=dict)
    config: WordingConfig = field(default_factory=WordingConfig)

    def add(self, command: str, wordings) -> None:
        """Adds wordings (in order, without repeats) to `command`'s family."""
        family = self.templates.setdefault(command, [command])
        for w in wordings:
            w = str(w).strip()
            if w and w not in family:
                family.append(w)

    def add_scene(self, descriptions) -> None:
        """One scene's descriptions, canonical first (as /sim/episode carries them): the canonical
        command's family gains the others."""
        descriptions = list(descriptions)
        if descriptions:
            self.add(descriptions[0], descriptions[1:])

    def family(self, command: str) -> list[str]:
        return self.templates.get(command, [command])

    def draw(self, command: str, rng: np.random.Generator) -> str:
        """The words one training sample of `command` gets."""
        if self.config.mode == "canonical" or (self.config.canonical_p and rng.random() < self.config.canonical_p):
            return command
        family = self.family(command)
        template = family[rng.integers(len(family))]
        return template if self.config.mode == "templates" else rewrite(template, rng, self.config)

    def examples(self, command: str, n: int, seed: int = 0) -> list[str]:
        """The family's templates plus distinct generated wordings, at most n in all (for a
        checkpoint's record of what it was trained to follow)."""
        out = list(self.family(command))[:n]
        rng = np.random.default_rng(seed)
        for _ in range(8 * n):
            if len(out) >= n:
                break
            w = self.draw(command, rng)
            if w not in out:
                out.append(w)
        return out


def load_wordings(path) -> dict[str, list[str]]:
    """A user's wordings YAML -> {command: [wordings]}; ValueError says what is malformed."""
    import yaml  # lazy: only when a user's file is read

    path = Path(path)
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a wordings file maps each command to a list of wordings")
    out = {}
    for command, wordings in data.items():
        if not isinstance(command, str) or not isinstance(wordings, list) or not all(isinstance(w, str) for w in wordings):
            raise ValueError(f"{path}: {command!r} must map to a list of strings")
        out[command.strip()] = [w.strip() for w in wordings if w.strip()]
    return out
