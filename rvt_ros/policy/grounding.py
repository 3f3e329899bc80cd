"""Refuse commands a checkpoint cannot ground: words of no task it was trained on, or objects the
scene does not have.

A command is groundable when (1) the text encoder accepts it (not empty, not too long, printable),
(2) its sentence embedding (all-MiniLM-L6-v2, rvt_ros.policy.text) has a cosine similarity of at
least `min_similarity` with some wording the checkpoint was trained on (its config.json "language"
record: per task, its commands with examples of their wordings), and (3) where the world names its objects (the
simulator's /sim/episode bodies), the scene has every kind of object the nearest task's training
scenes all had, and an object of every colour the command names. The threshold is tuned on
validation commands and measured on a frozen test set (`rvt-ros eval grounding`, docs/training.md).

A groundable command also names the trained command the policy acts on in its place
(`Verdict.trained_command`): of the trained commands whose slot words (the words that tell their
task's commands apart: colours, counts, sides, directions) are the typed ones in their order, and
whose task's objects the scene has, the one whose recorded wordings' mean embedding is most similar.
A command whose slot words no trained command has, in that order, is acted on as typed.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import torch

from rvt_ros.policy.text import TextEncoderError, validate_command
from rvt_ros.policy.wordings import SYNONYMS

#: Cosine similarity below which a command matches no trained wording (tuned on validation
#: commands, rvt_ros.learning.evaluate.grounding; the checkpoint's record may give its own).
DEFAULT_MIN_SIMILARITY = 0.5
#: How much less similar the nearest wording of a task the scene can hold may be than the nearest
#: overall (validation: held-out wordings <= 0.07 less, commands for absent objects >= 0.37).
DEFAULT_MAX_GAP = 0.2
#: Words that order a command's parts; they tell trained commands apart ("then") but are no slot.
CONNECTIVES = frozenset({"then", "and", "after", "before", "first", "next", "finally", "last", "second", "third"})
#: Counts as the trained commands write them ("stack 2 red blocks"); not "one" ("the blue one").
NUMBER_WORDS = {"two": "2", "three": "3", "four": "4", "five": "5", "six": "6", "seven": "7", "eight": "8", "nine": "9"}
_WORD = re.compile(r"[a-z0-9]+(?:-[a-z0-9]+)*")


def words(text: str) -> list[str]:
    """Lower-case words of a text, counts as digits, hyphens dropped: "Stack two red blocks" ->
    ["stack", "2", "red", "blocks"], "counter-clockwise" -> ["counterclockwise"]."""
    return [NUMBER_WORDS.get(w, w) for w in (m.replace("-", "") for m in _WORD.findall(text.lower()))]


@dataclass
class Verdict:
    """ok: the command may be acted on; reason: why not ("" when ok); task / command: the nearest
    trained task and command; similarity: the cosine to the nearest trained wording; trained_command:
    the trained command to act on in the typed one's place (None: act on the typed text)."""

    ok: bool
    reason: str = ""
    task: str | None = None
    command: str | None = None
    similarity: float | None = None
    trained_command: str | None = None


@dataclass
class SceneObjects:
    """What the world says its scene holds: the kinds ("cabinet", "block", ...) and colours of its objects."""

    kinds: frozenset
    colors: frozenset

    @classmethod
    def from_episode(cls, episode: dict | None) -> "SceneObjects | None":
        """From a /sim/episode message; None when it names no bodies (a real robot's world)."""
        bodies = (episode or {}).get("bodies") or []
        if not bodies:
            return None
        return cls(frozenset(b["kind"] for b in bodies if b.get("kind")),
                   frozenset(b["color"] for b in bodies if isinstance(b.get("color"), str)))


def color_words() -> set[str]:
    """English colour names a command may use: the CSS4 names (matplotlib's list, "grey" and "gold" among them)."""
    from matplotlib.colors import CSS4_COLORS  # lazy: matplotlib only for its colour names

    return set(CSS4_COLORS)


class Grounding:
    """record: a checkpoint's config.json "language" ({"commands": [{"task", "command", "wordings"}],
    "scenes": {task: {"kinds", "colors", "free_colors"}}, optional "min_similarity" and "max_gap"}); encoder: an object
    with sentence_embeddings(texts) -> (N, D) unit vectors (MiniLMEncoder)."""

    def __init__(self, record: dict, encoder, min_similarity: float | None = None):
        self.encoder = encoder
        self.min_similarity = float(min_similarity if min_similarity is not None
                                    else record.get("min_similarity", DEFAULT_MIN_SIMILARITY))
        self.max_gap = float(record.get("max_gap", DEFAULT_MAX_GAP))
        self.scenes = record.get("scenes") or {}
        rows = [(c["task"], c["command"], w) for c in record.get("commands") or [] for w in c.get("wordings") or [c["command"]]]
        if not rows:
            raise ValueError("the checkpoint records no trained commands to ground a command against")
        self.tasks, self.commands, self.wordings = zip(*rows)
        self.task_names = sorted(set(self.tasks))
        self.task_of_wording = torch.tensor([self.task_names.index(t) for t in self.tasks])  # (W,)
        self.embeddings = encoder.sentence_embeddings(list(self.wordings))  # (W, D)
        # colour words: the CSS names and every colour a trained scene shows
        self.colors = color_words() | {c for f in self.scenes.values() for c in f.get("colors", []) + f.get("free_colors", [])}
        self._color_words = re.compile(r"\b(" + "|".join(sorted(map(re.escape, self.colors), key=len, reverse=True)) + r")\b")
        # slot words per task: in some of its trained commands but not all (no connective), and every colour
        # and count they name; a colour of a fixed part (the grey tray) is none
        self.slot_words = {}
        for task in self.task_names:
            sets = [set(words(c)) for c in set(c for t, c in zip(self.tasks, self.commands) if t == task)]
            named = set().union(*sets)
            free = set((self.scenes.get(task) or {}).get("free_colors", []))
            values = {w for w in named if w in self.colors or w.isdigit()}
            self.slot_words[task] = frozenset(((named - set.intersection(*sets) - CONNECTIVES) | values) - free)
        # one-word synonyms of slot words (the wording generator's: "centre" for "middle")
        every_slot = set().union(*self.slot_words.values())
        self.slot_synonyms = {alias[0]: word for word, alternatives in SYNONYMS.items() if word in every_slot
                              for alias in map(words, alternatives) if len(alias) == 1}
        # per trained command: its task, its slots, and weights (C, W) that turn similarities to every
        # wording into the cosine to the mean embedding of its own wordings (steadier than the nearest one)
        task_of_command = dict(zip(self.commands, self.tasks))
        self.trained = list(task_of_command)
        self.task_of_trained = [task_of_command[c] for c in self.trained]
        self.slots_of_trained = [self.slots(t, c) for t, c in zip(self.task_of_trained, self.trained)]
        index = {c: j for j, c in enumerate(self.trained)}
        member = torch.nn.functional.one_hot(torch.tensor([index[c] for c in self.commands]), len(self.trained)).T.float()  # (C, W)
        member = member / member.sum(1, keepdim=True)
        self.centroid_weights = member / (member @ self.embeddings).norm(dim=1, keepdim=True)

    def slots(self, task: str, text: str) -> tuple:
        """The slot words of `task` in a text, each once, in order of first mention: ("2", "red") for
        "stack two red blocks". A count, or a colour the task's training scenes never showed, is a slot too
        (one that no trained command names)."""
        vocabulary = self.slot_words.get(task, frozenset())
        facts = self.scenes.get(task) or {}
        seen = set(facts.get("colors", [])) | set(facts.get("free_colors", []))
        typed = (self.slot_synonyms.get(w, w) for w in words(text))
        return tuple(dict.fromkeys(w for w in typed if w in vocabulary or w.isdigit() or (w in self.colors and w not in seen)))

    def trained_command(self, text: str, sims: torch.Tensor, scene: SceneObjects | None = None) -> str | None:
        """The trained command to act on for `text` (sims (W,): its similarity to every trained
        wording): of those whose slots are the text's, in the same order, and whose task's objects
        the scene has, the one whose wordings' mean is most similar; None when none is (the text
        names a combination no trained command has)."""
        typed = {t: self.slots(t, text) for t in self.task_names}
        fits = dict(zip(self.task_names, self.tasks_the_scene_holds(scene)))
        candidates = [j for j, t in enumerate(self.task_of_trained) if fits[t] and self.slots_of_trained[j] == typed[t]]
        if not candidates:
            return None
        similarity = self.centroid_weights @ sims  # (C,)
        return self.trained[max(candidates, key=lambda j: float(similarity[j]))]

    def tasks_the_scene_holds(self, scene: SceneObjects | None) -> list[bool]:
        """Per task of task_names: does the scene have every kind of object its training scenes all had
        (always, for a world that names nothing)?"""
        return [scene is None or set(self.scenes.get(t, {}).get("kinds", [])) <= scene.kinds for t in self.task_names]

    def similarities(self, commands) -> torch.Tensor:
        """(N,) validated commands -> (N, W) cosine similarity to every trained wording."""
        return self.encoder.sentence_embeddings(list(commands)) @ self.embeddings.T

    def check(self, command, scene: SceneObjects | None = None) -> Verdict:
        """-> Verdict for one command in a scene (None: the world does not name its objects)."""
        return self.check_many([command], [scene])[0]

    def interpret(self, command: str, scene: SceneObjects | None = None, refuse: bool = True,
                  nearest_trained: bool = True) -> tuple[str | None, str]:
        """A command in a scene -> (why it is refused, or None; the words to act on: with
        nearest_trained its Verdict's trained_command where it has one, else the command)."""
        verdict = self.check(command, scene)
        if refuse and not verdict.ok:
            return verdict.reason, command
        return None, (verdict.trained_command if nearest_trained and verdict.trained_command else command)

    def check_many(self, commands, scenes) -> list[Verdict]:
        """-> a Verdict per command, each in its scene (a SceneObjects or None)."""
        return self.judge_many(self.compare(commands), scenes)

    def compare(self, commands) -> list:
        """Each command validated and compared with every trained wording: (text, (W,) cosine
        similarities), or the TextEncoderError that refuses it. Encodes the valid ones in one pass."""
        out: list = [None] * len(commands)
        valid = []
        for i, c in enumerate(commands):
            try:
                valid.append((i, validate_command(c)))
            except TextEncoderError as e:
                out[i] = e
        if valid:
            for (i, text), row in zip(valid, self.similarities([text for _, text in valid])):
                out[i] = (text, row)
        return out

    def judge_many(self, compared, scenes) -> list[Verdict]:
        """compare()'s results, each in its scene -> Verdicts at the current threshold."""
        return [Verdict(False, f"command refused: {c}") if isinstance(c, TextEncoderError) else self._judge(*c, scene)
                for c, scene in zip(compared, scenes)]

    def _judge(self, text: str, sims: torch.Tensor, scene: SceneObjects | None) -> Verdict:
        """sims (W,): the command's similarity to every trained wording. In a scene that names its
        objects, the nearest wording of a task whose objects the scene has stands in for the nearest
        overall when it is at most max_gap less similar (else the scene lacks what the command names)."""
        k = int(sims.argmax())
        best = Verdict(True, "", self.tasks[k], self.commands[k], float(sims[k]))
        if scene is not None:
            fits = torch.tensor(self.tasks_the_scene_holds(scene))[self.task_of_wording]
            if bool(fits.any()):
                j = int(torch.where(fits, sims, torch.full_like(sims, -2.0)).argmax())
                if best.similarity - float(sims[j]) <= self.max_gap:
                    best = Verdict(True, "", self.tasks[j], self.commands[j], float(sims[j]))
        if best.similarity < self.min_similarity:
            return Verdict(False, f"the command matches no task this policy was trained on (nearest: {best.command!r}, "
                                  f"similarity {best.similarity:.2f} < {self.min_similarity:.2f})", best.task, best.command, best.similarity)
        best.trained_command = self.trained_command(text, sims, scene)
        if scene is None:
            return best
        facts = self.scenes.get(best.task, {})
        missing = sorted(set(facts.get("kinds", [])) - scene.kinds)
        if missing:
            return Verdict(False, f"the scene has no {', '.join(missing)} for a {best.task} command (nearest: {best.command!r})",
                           best.task, best.command, best.similarity)
        named = set(self._color_words.findall(text.lower()))
        absent = sorted(named - scene.colors - set(facts.get("free_colors", [])))
        if absent:
            return Verdict(False, f"the scene has no {', '.join(absent)} object", best.task, best.command, best.similarity)
        return best


def checkpoint_grounding(agent) -> Grounding | None:
    """The command check of an Agent's checkpoint (its config's "language" record, encoded with the
    agent's text encoder), or None when the checkpoint has no record or the encoder cannot embed
    sentences."""
    record = agent.checkpoint.config.get("language") if agent.checkpoint is not None else None
    if not record or not hasattr(agent.text_encoder, "sentence_embeddings"):
        return None
    return Grounding(record, agent.text_encoder)
