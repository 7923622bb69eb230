"""Every Rerun call whose spelling changed between rerun-sdk releases.

rerun-sdk changes its Python API in most minor releases (0.23 renamed
``Scalar`` to ``Scalars``, ``set_time_seconds`` to ``set_time``, ``connect``
to ``connect_grpc``; 0.46 removed ``TimePanel(play_state=...)``).  The rest of
the project calls the functions below, never those spellings, so the next
rename is a change here only.  The tested release is the one pinned in
``deploy/requirements.lock``; ``pyproject.toml`` admits the range this module
supports.

Importing this module does not import Rerun; each function does.
"""

from __future__ import annotations

import inspect
from typing import Sequence

import numpy as np

TIMELINE = "scenario_time"
APPLICATION_ID = "mas"


def version() -> str:
    """The installed rerun-sdk version."""
    import rerun as rr

    return rr.__version__


def recording(recording_id: str | None, *, url: str | None = None, save: str | None = None,
              application_id: str = APPLICATION_ID, default_blueprint=None):
    """A recording stream of the run, connected to ``url`` (gRPC) or saving to ``save``."""
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if url is not None:
        if default_blueprint is None:
            rec.connect_grpc(url)
        else:
            rec.connect_grpc(url, default_blueprint=default_blueprint)
    elif save is not None:
        rec.save(str(save))
    return rec


def send_scalars(rec, path: str, times_s: Sequence[float] | np.ndarray,
                 values: Sequence[float] | np.ndarray) -> None:
    """One column of scalars at ``times_s`` (scenario seconds) on ``path``.

    ``values`` of shape ``(rows,)``: one series; ``(rows, k)``: ``k`` series on the one
    entity (instances ``0..k-1``), one row of ``k`` scalars per time.  The viewer's cost
    goes with the number of entities more than with their length, so a vector is one
    entity.
    """
    import rerun as rr

    v = np.asarray(values, dtype=float)
    cols = (rr.Scalars.columns(scalars=v) if v.ndim == 1 else
            rr.Scalars.columns(scalars=v.reshape(-1)).partition([v.shape[1]] * v.shape[0]))
    rr.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times_s))],
                    columns=cols, recording=rec)


def log_scalars(rec, t_s: float, values: dict[str, float]) -> None:
    """One scalar per path, all at scenario time ``t_s``."""
    import rerun as rr

    rr.set_time(TIMELINE, duration=t_s, recording=rec)
    for path, v in values.items():
        rr.log(path, rr.Scalars(float(v)), recording=rec)


def log_text(rec, t_s: float, path: str, text: str, level: str | None = None) -> None:
    """One text-log entry (an event) at scenario time ``t_s`` on ``path``."""
    import rerun as rr

    rr.set_time(TIMELINE, duration=t_s, recording=rec)
    rr.log(path, rr.TextLog(text, level=level), recording=rec)


def style_series(rec, path: str, name: str | Sequence[str],
                 rgb: Sequence[int] | Sequence[Sequence[int]]) -> None:
    """The legend name and colour of the line series at ``path`` (static): one name and
    one colour, or one of each per instance of a vector entity."""
    import rerun as rr

    names = [name] if isinstance(name, str) else list(name)
    rgbs = [rgb] if np.ndim(rgb) == 1 else list(rgb)
    rec.log(path, rr.SeriesLines(colors=[tuple(int(c) for c in x) for x in rgbs], names=names),
            static=True)


def log_markdown(rec, path: str, text: str) -> None:
    """A static Markdown document at ``path``."""
    import rerun as rr

    rec.log(path, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def time_panel(*, state: str = "collapsed", timeline: str = TIMELINE, follow: bool = True):
    """The time panel on ``timeline``.

    ``follow`` asks for the play state "following" (the cursor stays on the
    newest data) where the release takes one: up to 0.45.  From 0.46
    ``TimePanel`` has no play state and the viewer's own default applies.
    """
    import rerun.blueprint as rrb

    kwargs: dict = {"state": state, "timeline": timeline}
    if follow and "play_state" in inspect.signature(rrb.TimePanel.__init__).parameters:
        kwargs["play_state"] = "following"
    return rrb.TimePanel(**kwargs)
