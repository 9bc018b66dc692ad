"""The animation of a replay (`readjax.planning.replay`): every step's simulator images with its
caption, then the end state, as FILE.gif (Pillow) or FILE.mp4 (ffmpeg); `write_replays` draws the
first complete episode of each task and method of a run.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from readjax.task_paths import task_path
from readjax.errors import UserError
from readjax.planning import replay, summary

MAX_CAPTION_LINES = 14   # a caption longer than this ends with "... N more lines"


def _font(size: int = 13):
    from PIL import ImageFont
    import matplotlib
    path = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSansMono.ttf"
    try:
        return ImageFont.truetype(str(path), size)
    except OSError:
        return ImageFont.load_default()


def _wrap(lines: list[str], chars: int) -> list[str]:
    out = []
    for line in lines:
        while len(line) > chars:
            cut = line.rfind(" ", 0, chars)
            cut = cut if cut > chars // 2 else chars
            out.append(line[:cut])
            line = "    " + line[cut:].lstrip()
        out.append(line)
    return out


def compose(image: np.ndarray | None, lines: list[str], width: int, image_height: int, caption_lines_n: int,
            note: str | None = None) -> np.ndarray:
    """One frame: the simulator image (centred; a text panel when None) above the caption."""
    from PIL import Image, ImageDraw
    font = _font()
    lh = 17
    canvas = Image.new("RGB", (width, image_height + 10 + lh * caption_lines_n), (250, 250, 247))
    draw = ImageDraw.Draw(canvas)
    if image is not None:
        im = Image.fromarray(image)
        canvas.paste(im, ((width - im.width) // 2, 0))
    else:
        draw.rectangle([0, 0, width, image_height], fill=(228, 228, 224))
        draw.text((12, 12), _wrap([note or "no image"], max(20, (width - 24) // 8))[0], fill=(90, 90, 90), font=font)
    y = image_height + 5
    for k, line in enumerate(lines[:caption_lines_n]):
        color = (200, 30, 30) if line.startswith("!") else (30, 110, 40) if line.startswith("✓") else (20, 20, 20)
        draw.text((8, y + k * lh), line, fill=color, font=font)
    return np.asarray(canvas)


def frames(rep: replay.Replay, width: int | None = None) -> tuple[list[np.ndarray], list[int]]:
    """The animation's frames (every step's images with its caption, then the end state) and
    each frame's share of a step (1 for a step's first frame, 0 for motion frames)."""
    images = [im for s in rep.steps for im in s.frames if im is not None] + [
        im for im in rep.final_frames if im is not None]
    if images and max(im.shape[1] for im in images) < 400:       # small grids: twice the size
        _double(rep)
        images = [im for s in rep.steps for im in s.frames if im is not None] + [
            im for im in rep.final_frames if im is not None]
    iw = max((im.shape[1] for im in images), default=480)
    ih = max((im.shape[0] for im in images), default=120 if not images else 0)
    width = width or max(iw, 760)
    chars = (width - 16) // 8
    end = [f"{rep.record['task']} · {rep.record['method']} · seed {rep.record['seed']} · end: "
           + ("SUCCESS" if rep.success else "not solved") + f" after {len(rep.steps)} step(s)", rep.verdict()]
    wrapped = [_wrap(s.caption, chars) for s in rep.steps] + [_wrap(end, chars)]
    n_lines = min(MAX_CAPTION_LINES, max(len(w) for w in wrapped))
    wrapped = [w if len(w) <= n_lines else w[:n_lines - 1] + [f"... {len(w) - n_lines + 1} more lines (report.html has all)"]
               for w in wrapped]
    out, weights = [], []
    for s, lines in zip(rep.steps + [None], wrapped):
        ims = s.frames if s is not None else rep.final_frames
        for j, im in enumerate(ims):
            out.append(compose(im, lines, width, ih, n_lines, rep.render_note))
            weights.append(1 if j == 0 else 0)
    return out, weights


def _double(rep: replay.Replay) -> None:
    up = lambda im: None if im is None else np.repeat(np.repeat(im, 2, 0), 2, 1)
    for s in rep.steps:
        s.frames = [up(im) for im in s.frames]
    rep.final_frames = [up(im) for im in rep.final_frames]


def save(frames_: list[np.ndarray], weights: list[int], path: str | Path, fps: float = 1.0) -> Path:
    """The frames as FILE.gif (Pillow) or FILE.mp4 (ffmpeg): a step's first frame shows 1/fps
    seconds, its motion frames 1/20 s each, the end state three steps' time."""
    from PIL import Image
    path = Path(path)
    step_ms = int(1000 / fps)
    durations = [step_ms if w else 50 for w in weights]
    durations[-1] = 3 * step_ms
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        ims = [Image.fromarray(f) for f in frames_]
        ims[0].save(path, save_all=True, append_images=ims[1:], loop=0, duration=durations, optimize=True)
        return path
    if path.suffix.lower() == ".mp4":
        ffmpeg = shutil.which("ffmpeg")
        if ffmpeg is None:
            raise UserError(f"--out {path}: MP4 needs ffmpeg on PATH (apt-get install ffmpeg); write a .gif instead")
        h, w = frames_[0].shape[:2]
        concat = [(f, d) for f, d in zip(frames_, durations)]
        rate = 20
        cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", str(rate), "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", str(path)]
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE)
        for f, d in concat:
            for _ in range(max(1, round(d * rate / 1000))):
                proc.stdin.write(np.ascontiguousarray(f, np.uint8).tobytes())
        proc.stdin.close()
        if proc.wait():
            raise UserError(f"ffmpeg could not write {path} (exit code {proc.returncode})")
        return path
    raise UserError(f"--out {path}: the animation is a .gif or an .mp4 file")


def gif_path(run: str | Path, task: str, method: str, seed: int) -> Path:
    """RUN/replays/TASK_METHOD_sSEED.gif, the task's '/' as '_' and a module's ':' as '+'
    (`readjax.task_paths.task_path`: a GIF written with the ':' is still found)."""
    return task_path(Path(run) / "replays", task, flat=True, suffix=f"_{method}_s{seed}.gif")


def write_replays(run: str | Path, limit: int = 4, warn=None) -> list[Path]:
    """GIFs of the first complete episode of each (task, method) of a run, `limit` at most, in
    RUN/replays/ (evaluate's wandb dashboard shows them); an episode that cannot be replayed is
    skipped with a warning, a replay that diverges from its log is written and says so."""
    warn = warn or (lambda text: print(f"warning: {text}", file=sys.stderr))
    firsts: dict = {}
    for e in summary.latest(replay.read_log(run, skip_bad_lines=True, warn=warn)):
        if summary.is_complete(e) and e.get("start", "reset") == "reset":
            firsts.setdefault((e["task"], e["method"]), e)
    written = []
    for (task, method), rec in list(firsts.items())[:limit]:
        try:
            rep = replay.replay(replay.record_task(rec), rec, replay.run_alpha(run, task), warn=warn)
            if not rep.matches:
                warn(f"{task} {method} seed {rec['seed']}: {rep.verdict()}")
            written.append(save(*frames(rep), gif_path(run, task, method, int(rec["seed"]))))
        except Exception as e:      # a replay is an illustration: it never fails the evaluation
            warn(f"no replay of {task} {method} seed {rec['seed']}: {type(e).__name__}: {e}")
    return written


