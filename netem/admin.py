"""netem's admin protocol: the JSON requests of ``netem admin`` and how a proxy answers them.

A queryable on ``mas/<run>/netem/admin`` answers a JSON request (the query
payload; none means ``get``)::

    {"op": "get"}                                              -> {"ok": true, "shard": "0/1", "links": [table, ...]}
    {"op": "set_profile", "link": "obs/2/4", "profile": {...}} -> {"ok": true, "shard": "0/1", "link": table}
    {"op": "set_link", "link": "obs/2/4", "table": {...}}      -> {"ok": true, "shard": "0/1", "link": table}
    {"op": "fault", "fault": {...}}                            -> {"ok": true, "shard": "0/1", "fault": table,
                                                                   "index": 5, "label": "...", "links": [...]}
                                                               or {"ok": false, "error": "profile.omega: ..."}

``set_profile`` replaces the delay profile, validated exactly as in the
scenario file.  ``set_link`` replaces any of the link table's keys but
``kind``, ``src`` and ``dst`` (:func:`scenario.links.update_link`; errors name the
key as ``table.<key>``).  Either applies to messages offered from then on
(:meth:`netem.scheduler.Scheduler.replace_link`; a new profile supersedes the
link's profile faults before now); on any error nothing changes.  ``fault`` adds one network fault to
the running schedule: a table of the ``[[faults]]`` format (``outage``,
``partition``, ``profile`` or ``loss``, in scenario seconds), validated by
:mod:`scenario.faults` and checked against the scenario's links (errors name the
key as ``fault.<key>``); a ``kill`` is the supervisor's and is refused, as is a
window that is already over.  A restarted netem re-reads the scenario's own
faults, not those added here.

With several shards, only the shard serving the link answers a
``set_profile`` or ``set_link`` (a link in no shard gets its error from shard
0); a ``fault`` is answered by every shard serving one of its links, an
invalid one by shard 0 only.
"""

from __future__ import annotations

import json
import logging
from typing import Any

from mascore.errors import ConfigError

# The proxy's side imports the parsers when it answers (``netem admin``, the client,
# loads none of them).  ``proxy`` below is a :class:`netem.proxy.DelayProxy`.

__all__ = ["ADMIN_OPS", "admin_request", "handle_admin"]

log = logging.getLogger("netem.proxy")

ADMIN_OPS = ("get", "set_profile", "set_link", "fault")
_OPS_TEXT = "get, set_profile, set_link or fault"


# --------------------------------------------------------------------------- the client's side


def admin_request(op: str, link: str | None = None, value: str | None = None) -> dict:
    """The admin queryable's JSON request for ``netem admin OP [LINK] [JSON]``.

    ``fault`` takes one argument, the fault's table as JSON (``netem admin
    fault '{"kind": "outage", ...}'``).

    Raises
    ------
    ConfigError
        A missing or extra argument, or a value that is not JSON.
    """
    if op == "get":
        if link is not None or value is not None:
            raise ConfigError("get: takes no LINK or value")
        return {"op": "get"}
    if op == "fault":
        if link is None or value is not None:
            raise ConfigError("fault: expected one JSON table, e.g. '{\"kind\": \"outage\", "
                              "\"links\": [\"obs/2/3\"], \"start\": 100, \"stop\": 130}'")
        try:
            return {"op": "fault", "fault": json.loads(link)}
        except ValueError as exc:
            raise ConfigError(f"fault: the table is not JSON ({exc})") from None
    if op not in ("set_profile", "set_link"):
        raise ConfigError(f"OP: expected {_OPS_TEXT}, got {op!r}")
    arg = "profile" if op == "set_profile" else "table"
    if link is None or value is None:
        raise ConfigError(f"{op}: expected LINK (e.g. obs/2/4) and a JSON {arg}")
    try:
        parsed = json.loads(value)
    except ValueError as exc:
        raise ConfigError(f"{op}: the {arg} is not JSON ({exc})") from None
    return {"op": op, "link": link, arg: parsed}


# --------------------------------------------------------------------------- the proxy's side


def handle_admin(proxy: Any, request: bytes | None) -> dict | None:
    """Answer one admin request (see the module docstring); never raises.

    Returns
    -------
    dict or None
        The JSON reply; None when another shard answers.
    """
    from scenario.links import update_link
    from scenario.profiles import parse_profile

    try:
        req = json.loads(request) if request else {"op": "get"}
    except (ValueError, UnicodeDecodeError) as exc:
        return {"ok": False, "error": f"request: not JSON: {exc}"}
    if not isinstance(req, dict):
        return {"ok": False, "error": "request: must be a JSON object"}
    op = req.get("op", "get")
    if op == "get":
        with proxy._lock:
            tabs = [s.to_table() for s in proxy.sched.links.values()]
        return {"ok": True, "shard": proxy.shard_name, "links": tabs}
    if op == "fault":
        return _fault(proxy, req)
    if op not in ("set_profile", "set_link"):
        return {"ok": False, "error": f"op: must be {_OPS_TEXT}, got {op!r}"}
    arg = "profile" if op == "set_profile" else "table"
    name = req.get("link")
    if not isinstance(name, str):
        return {"ok": False, "error": "link: required, e.g. \"obs/2/4\""}
    for k in req:
        if k not in ("op", "link", arg):
            return {"ok": False, "error": f"{k}: unknown key (allowed: op, link, {arg})"}
    sched = proxy.sched
    if name not in sched.links:
        if name in proxy.all_links or proxy.shard[0] != 0:
            return None
        return {"ok": False, "error": f"link: no link {name!r} in this scenario"}
    if arg not in req:
        return {"ok": False, "error": f"{arg}: required"}
    base_dir = proxy.config.base_dir
    if op == "set_profile":
        try:
            prof = parse_profile(req["profile"], base_dir=base_dir, where="profile")
        except ConfigError as exc:
            return {"ok": False, "error": str(exc)}
        with proxy._lock:
            spec = sched.set_profile(name, prof, now_ns=proxy.clock.now_ns())
        log.info("link %s: profile now %s", name, prof.describe())
        return {"ok": True, "shard": proxy.shard_name, "link": spec.to_table()}
    # set_link: validate outside the lock (a trace profile reads a file), then
    # swap in only if no other admin request changed the link meanwhile.
    with proxy._lock:
        old = sched.link(name)
    try:
        spec = update_link(old, req["table"], base_dir=base_dir, where="table")
    except ConfigError as exc:
        return {"ok": False, "error": str(exc)}
    with proxy._lock:
        if sched.link(name) is not old:
            return {"ok": False, "error": f"link: {name} was changed by another request "
                                          "meanwhile; nothing done, send it again"}
        sched.replace_link(spec, reseed="seed" in req["table"], now_ns=proxy.clock.now_ns())
    log.info("link %s: now %s", name, json.dumps(spec.to_table()))
    return {"ok": True, "shard": proxy.shard_name, "link": spec.to_table()}


def _fault(proxy: Any, req: dict) -> dict | None:
    """The ``fault`` op: validate the table, add the fault to this shard's schedule."""
    from scenario.faults import KINDS, check_fault, fault_label, kind_of, parse_fault

    def refuse(error: str) -> dict | None:     # every shard sees the same error: one answers
        return {"ok": False, "error": error} if proxy.shard[0] == 0 else None

    for k in req:
        if k not in ("op", "fault"):
            return refuse(f"{k}: unknown key (allowed: op, fault)")
    if "fault" not in req:
        return refuse("fault: required (a [[faults]] table as JSON)")
    index = proxy.next_fault_index()
    try:
        f = parse_fault(req["fault"], index=index, base_dir=proxy.config.base_dir)
        if kind_of(f).applies != "netem":
            ours = [k for k, v in KINDS.items() if v.applies == "netem"]
            ours = ", ".join(ours[:-1]) + f" or {ours[-1]}"
            return refuse(f"fault.kind: a {kind_of(f).name} is the supervisor's (a process "
                          f"fault); netem takes {ours}")
        f = check_fault(f, proxy.all_links, proxy.agent_ids)
    except ConfigError as exc:
        return refuse(str(exc))
    now = proxy.clock.now()
    if f.stop <= now:
        return refuse(f"fault.stop: the window [{f.start:g}, {f.stop:g}) is over (scenario "
                      f"time now {now:.3f} s)")
    mine = proxy.add_fault(f)
    if not mine:
        return None                            # another shard's links
    return {"ok": True, "shard": proxy.shard_name, "fault": f.to_table(), "index": f.index,
            "label": fault_label(f), "links": list(mine)}
