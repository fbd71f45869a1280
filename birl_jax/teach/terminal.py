"""The terminal interface of ``birl-jax teach``: the world and the beliefs as plain text, answers on stdin.

One answer a line: an utterance of the vocabulary, an empty line for silence, ``:done``
to finish (the end of input and Ctrl-C finish too, with exit status 0), ``:help`` for the
allowed answers. It works over ssh and in a pipe (``birl-jax teach --ui terminal <
answers.txt``); on a terminal the screen is cleared between steps.

A signals session (``run_signals_terminal``) reads one signal a line instead, its numbers separated by spaces
or commas (``0.3 -1.2``); with an LSL source it shows each step as the stream's samples arrive.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

from birl_jax.teach.engine import PROFILE_NAMES, AnswerError, StaleAnswer, TeachSession
from birl_jax.teach.signals import SignalError, SignalsTeachSession

__all__ = ["print_summary", "render", "render_signals", "run_signals_terminal", "run_terminal"]

ARROWS = {"up": "^", "down": "v", "left": "<", "right": ">", "stay": "o", "collect": "+", "release": "-"}
DONE, HELP = ":done", ":help"


def _bar(p: float, width: int = 20) -> str:
    filled = int(round(max(0.0, min(1.0, p)) * width))
    return "#" * filled + "." * (width - filled)


def _heat_maps(collect, delivery, size: int) -> list[str]:
    """One small grid per class, side by side."""
    width = max(2 * size, 16)
    heads = [f"class {k} ({p:.2f})".ljust(width) for k, p in enumerate(collect, start=1)]
    rows = ["  " + "  ".join(heads)]
    for r in range(size):
        grids = []
        for cells in delivery:
            marks = ["." if p < 0.05 else str(min(9, int(p * 10))) for p in cells[r * size:(r + 1) * size]]
            grids.append(" ".join(marks).ljust(width))
        rows.append("  " + "  ".join(grids))
    return rows


def legend_example(num_classes: int, size: int) -> str:
    """A task label of ``num_classes`` classes on a ``size x size`` grid, the legend's example."""
    collect = ",".join("1" if k % 2 == 0 else "0" for k in range(num_classes))
    dest = ",".join(str((3 * size + 2 - k) % (size * size)) for k in range(num_classes))
    return f"collect={collect} dest={dest}"


def render(state: dict[str, Any]) -> str:
    """The screen of one step: the grid (R the robot, its action's arrow, the number of the object it sees, the
    letter of the one it holds), what it sees and holds, then the beliefs."""
    world, beliefs = state["world"], state["beliefs"]
    size, (row, col) = world["size"], world["robot"]
    action = state["action"]
    held_letter = chr(ord("a") + world["held"] - 1) if world["held"] else " "
    lines = [f"step {state['step'] + 1}: the robot does '{action}' here"]
    border = "+" + "----+" * size
    for r in range(size):
        cells = [f"R{ARROWS[action]}{world['visible'] or ' '}{held_letter}" if (r, c) == (row, col) else "  . "
                 for c in range(size)]
        lines += [border, "|" + "|".join(cells) + "|"]
    lines.append(border)
    seen = f"object {world['visible']} (its number beside R)" if world["visible"] else "no object"
    held = f"object {world['held']} (the letter '{held_letter}' beside R)" if world["held"] else "nothing"
    lines.append(f"the robot at row {row}, col {col} sees {seen} and holds {held};  "
                 f"action: {action} ({ARROWS[action]})")
    lines.append("")
    lines.append(f"most probable tasks ({legend_example(len(beliefs['collect']), size)}: class k's object collected "
                 f"(1) or left (0), and delivered to cell dest[k] = row x {size} + column, from 0 at the top left):")
    for label, p in beliefs["tasks"]:
        lines.append(f"  {p:6.3f}  {label}")
    lines.append("where each class is delivered (0-9: tenths of P(collect and deliver to the cell); '.' < 0.05):")
    lines += _heat_maps(beliefs["collect"], beliefs["delivery"], size)
    lines.append("feedback profile (correct action / wrong action):")
    for name, w in zip(PROFILE_NAMES, beliefs["profiles"]):
        lines.append(f"  {_bar(w)} {w:5.3f}  {name}")
    lines.append("what the words mean (most probable meaning, its probability):")
    for word, row_ in beliefs["meanings"].items():
        meaning, p = max(row_.items(), key=lambda item: item[1])
        lines.append(f"  {word:>8s}: {meaning:<8s} {p:5.2f}")
    return "\n".join(lines)


def _allowed(session: TeachSession) -> str:
    words = [u for u in session.vocabulary.utterances if u]
    return f"answer with one of: {', '.join(words)}; an empty line for silence; {DONE} to finish"


def run_terminal(session: TeachSession, stdin: TextIO | None = None, stdout: TextIO | None = None) -> int:
    """The interactive loop; returns the exit status (0 when the session ends by ``:done`` or end of input)."""
    stdin, stdout = stdin or sys.stdin, stdout or sys.stdout
    clear = stdout.isatty()
    interactive = bool(getattr(stdin, "isatty", lambda: False)())

    def say(text: str = "") -> None:
        stdout.write(text + "\n")
        stdout.flush()

    say(f"birl-jax teach: logging to {session.log_path}")
    say("compiling the learner...")
    session.prepare()
    state = session.state()
    if state["step"]:
        say(f"resumed: {state['step']} steps replayed from the log")
    while not state["done"]:
        if clear:
            stdout.write("\x1b[2J\x1b[H")
        say(render(state))
        say(_allowed(session))
        stdout.write(f"answer {state['step'] + 1}> ")
        stdout.flush()
        try:
            line = stdin.readline()
        except KeyboardInterrupt:  # Ctrl-C: as ':done' (every answered step is in the log already)
            line = ""
        if not line:  # end of input: as ':done'
            say("")
            break
        answer = line.rstrip("\r\n").strip()
        if not interactive:  # input from a pipe is not echoed: show it, ending the prompt's line
            say(answer)
        if answer == DONE:
            break
        if answer == HELP:
            continue
        try:
            state = session.answer(answer, state["step"])
        except (AnswerError, StaleAnswer) as err:
            say(f"not recorded: {err}")
            state = {**state, "done": session.is_done}  # a session that ended (its log lost) stops asking
    ended = session.done()  # an ended session keeps its reason
    print_summary(ended, say)
    return 0


def render_signals(state: dict[str, Any]) -> str:
    """The screen of one signals step: the grid (R where the robot is now, its move's arrow beside it, ``*`` the
    identified goal, 0-9 the tenths of each cell's goal probability), the move, the beliefs."""
    move = state["actions"][state["action"]]
    lines = [f"signal {state['step'] + 1}: the robot did {move}: state {state['state']} -> {state['next_state']}"]
    n = state["grid"]
    if n:
        arrows = {"N": "^", "S": "v", "E": ">", "W": "<", "noop": "o"}
        for row in range(n):
            cells = []
            for col in range(n):
                s = row + n * col  # the world's column-major states
                mark = str(min(9, int(state["posterior"][s] * 10)))
                if s == state["identified"]:
                    mark = "*"
                cells.append(f"R{arrows.get(move, '?')}" if s == state["next_state"] else f" {mark}")
            lines.append(" ".join(cells))
    identified = "none yet" if state["identified"] is None else f"goal {state['identified']}"
    lines.append(f"identified: {identified}; most probable goal {state['best']} (confidence "
                 f"{state['confidence']:.3f}); tasks done: {', '.join(map(str, state['tasks'])) or 'none'}")
    return "\n".join(lines)


def run_signals_terminal(session: SignalsTeachSession, feed=None, stdin: TextIO | None = None,
                         stdout: TextIO | None = None) -> int:
    """A signals session in the terminal: a signal a line (``feed``: an LSL stream's reader instead); returns the
    exit status (0 when it ends by ``:done``, the end of input or Ctrl-C)."""
    stdin, stdout = stdin or sys.stdin, stdout or sys.stdout

    def say(text: str = "") -> None:
        stdout.write(text + "\n")
        stdout.flush()

    say(f"birl-jax teach: logging to {session.log_path}; compiling the learner...")
    session.prepare()
    if session.step:
        say(f"resumed: {session.step} signals replayed from the log")
    try:
        if feed is not None:
            say(render_signals(session.state()))
            feed.run(session, say, on_step=lambda state: say(render_signals(state)))
        else:
            _read_signals(session, stdin, say)
    except KeyboardInterrupt:  # every recorded signal is in the log already
        say("")
    print_summary(session.done(), say)
    return 0


def _read_signals(session: SignalsTeachSession, stdin: TextIO, say) -> None:
    state = session.state()
    while not state["done"]:
        say(render_signals(state))
        say(f"a signal: {session.dim} numbers (spaces or commas between them); {DONE} to finish")
        line = stdin.readline()
        if not line or line.strip() == DONE:
            return
        if line.strip() == HELP:
            continue
        try:
            values = [float(v) for v in line.replace(",", " ").split()]
            state = session.signal(values, state["step"])
        except ValueError as err:  # not numbers, or a SignalError (nothing recorded)
            say(f"not recorded: {err if isinstance(err, SignalError) else 'numbers only, e.g. 0.3 -1.2'}")
        except StaleAnswer as err:
            say(f"not recorded: {err}")
            state = {**state, "done": session.is_done}


def print_summary(ended: dict[str, Any], say) -> None:
    summary = ended["summary"]
    if "goal" in summary:  # a signals session's
        say(f"session over after {summary['steps']} signals ({summary['reason']})")
        say(f"  most probable goal: {summary['goal']} (confidence {summary['confidence']:.3f}); identified: "
            f"{'none' if summary['identified'] is None else summary['identified']}; tasks done: {', '.join(map(str, summary['tasks'])) or 'none'}")
        if summary["median_step_seconds"] is not None:
            say(f"  median step latency: {summary['median_step_seconds'] * 1000:.1f} ms")
        say(f"the log: {ended['log']} (birl-jax replay {ended['log']} --json)")
        return
    say(f"session over after {summary['steps']} steps ({summary['reason']})")
    say(f"  task: {summary['task']} (probability {summary['task_probability']:.3f})")
    say(f"  profile: {PROFILE_NAMES[summary['profile'] - 1]} (weight {summary['profile_weight']:.3f})")
    meanings = ", ".join(f"{w} = {m} ({summary['meaning_probabilities'][w]:.2f})"
                         for w, m in summary["meanings"].items())
    say(f"  meanings: {meanings}")
    if summary["median_step_seconds"] is not None:
        say(f"  median step latency: {summary['median_step_seconds'] * 1000:.0f} ms")
    say(f"the log: {ended['log']} (birl-jax replay {ended['log']} --method particles)")
