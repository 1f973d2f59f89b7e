"""JUnit XML of a regression run, for CI servers (reads the ``regress.json`` record only).

One ``<testsuite>`` per run, one ``<testcase>`` per case (``classname`` = ``smcilc.<suite>``):

==========  =================================================================================
verdict     element
==========  =================================================================================
pass        none (a passing test case)
fail        ``<failure type="regression">``: the failed comparisons, one per line, with numbers
stale       ``<failure type="stale-baseline">``: the baseline comes from a different scenario
error       ``<error type="KIND">``: the plant failed, a worker was lost, ... (KIND from the record)
new         ``<skipped>``: no baseline yet
missing     ``<skipped>``: a baseline folder of a case the suite no longer has
==========  =================================================================================

Each test case carries ``<properties>``: verdict, improved, scenario hash (the campaign's identity), FMU
file and sha256, the baseline's FMU sha256, the code that ran (``smcilc_version``, ``smcilc_commit``,
``smcilc_modified``), fmpy / numpy / Python versions and platform.

The ``<testsuite>``'s ``timestamp`` is the run's start in UTC as ``YYYY-MM-DDTHH:MM:SS`` (no offset: the
Ant/Jenkins JUnit schema's pattern, which GitLab reads too), with ``hostname``; every text and attribute is
passed through :func:`xml_safe`, so an FMU log with control characters in an error message still gives a
well-formed file.
"""

from __future__ import annotations

import datetime as dt
import re
import socket
import xml.etree.ElementTree as ET
from pathlib import Path

from smcilc.cosim.io import write_text_atomic

__all__ = ["junit_timestamp", "junit_xml", "write_junit", "xml_safe"]

# characters XML 1.0 forbids (its Char production: tab, newline, carriage return, U+0020-U+D7FF, U+E000-U+FFFD,
# U+10000-U+10FFFF); lone surrogates included
_FORBIDDEN = re.compile("[^\t\n\r\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def xml_safe(text: str) -> str:
    """``text`` with every character XML 1.0 forbids written as a visible escape (``\\x01``, ``\\ufffe``)."""
    return _FORBIDDEN.sub(lambda m: f"\\x{ord(m.group()):02x}" if ord(m.group()) < 0x100
                          else f"\\u{ord(m.group()):04x}", text)


def junit_timestamp(started: str) -> str:
    """An ISO 8601 start time (any offset) as the JUnit schema's ``YYYY-MM-DDTHH:MM:SS`` in UTC."""
    when = dt.datetime.fromisoformat(started)
    if when.tzinfo is not None:
        when = when.astimezone(dt.timezone.utc).replace(tzinfo=None)
    return when.strftime("%Y-%m-%dT%H:%M:%S")


def _sanitize(root: ET.Element) -> None:
    for element in root.iter():
        if element.text:
            element.text = xml_safe(element.text)
        for key, value in element.attrib.items():
            element.attrib[key] = xml_safe(value)


def _properties(parent: ET.Element, values: dict) -> None:
    props = ET.SubElement(parent, "properties")
    for name, value in values.items():
        if value is not None:
            ET.SubElement(props, "property", name=name, value=str(value))


def _version_properties(versions: dict) -> dict:
    """``<library>_version`` per library; the code (a :func:`smcilc.cosim.version.code_version` record) as
    ``smcilc_version``, ``smcilc_commit`` and ``smcilc_modified``."""
    out = {}
    for name, value in versions.items():
        if isinstance(value, dict):
            modified = value.get("modified")
            out.update({f"{name}_version": value.get("version"), f"{name}_commit": value.get("commit"),
                        f"{name}_modified": None if modified is None else str(modified).lower()})
        else:
            out[f"{name}_version"] = value
    return out


def _case_properties(entry: dict) -> dict:
    fmu, versions = entry.get("fmu") or {}, entry.get("versions") or {}
    return {"verdict": entry["verdict"], "improved": str(entry["improved"]).lower(),
            "scenario": entry["scenario"]["source"], "scenario_hash": entry["scenario"]["hash"],
            "fmu": fmu.get("file"), "fmu_sha256": fmu.get("sha256"),
            "baseline_fmu_sha256": entry.get("baseline_fmu_sha256"),
            **_version_properties(versions), "platform": entry.get("platform"),
            "baseline_updated": str(entry["baseline_updated"]).lower()}


def junit_xml(record: dict, timing: dict | None = None) -> str:
    """The JUnit XML text of a run.

    Parameters
    ----------
    record : dict
        The ``regress.json`` record.
    timing : dict, optional
        The ``timing.json`` record (test-case times and the run's timestamp).
    """
    timing = timing or {}
    times = timing.get("cases", {})
    suite_name = record["suite"]["name"]
    entries = record["cases"]
    verdicts = [e["verdict"] for e in entries]
    failures = verdicts.count("fail") + verdicts.count("stale")
    errors = verdicts.count("error")
    skipped = verdicts.count("new") + len(record["missing"])
    tests = len(entries) + len(record["missing"])
    total = f"{timing['wall_time_s']:.3f}" if isinstance(timing.get("wall_time_s"), float) else "0"
    root = ET.Element("testsuites", name=f"smcilc regress {suite_name}", tests=str(tests), failures=str(failures),
                      errors=str(errors), skipped=str(skipped), time=total)
    suite = ET.SubElement(root, "testsuite", name=suite_name, tests=str(tests), failures=str(failures),
                          errors=str(errors), skipped=str(skipped), time=total)
    if timing.get("started"):
        suite.set("timestamp", junit_timestamp(timing["started"]))
    suite.set("hostname", socket.gethostname() or "localhost")
    _properties(suite, {"suite_file": record["suite"]["file"], "baseline": record["baseline"],
                        "engine": timing.get("engine"), "run_id": timing.get("run_id"),
                        "started_utc": timing.get("started"),
                        "update_baseline": record["update_baseline"] or "no",
                        "baseline_rewritten": ",".join(record.get("baseline_rewritten") or []) or None})
    for entry in entries:
        wall = times.get(entry["name"], {}).get("wall_time_s")
        case = ET.SubElement(suite, "testcase", classname=f"smcilc.{suite_name}", name=entry["name"],
                             time=f"{wall:.3f}" if isinstance(wall, float) and wall == wall else "0")
        _properties(case, _case_properties(entry))
        failed = [c for c in entry["comparisons"] if not c["passed"]]
        lines = "\n".join(f"{'ok  ' if c['passed'] else 'FAIL'} {c['name']}: {c['detail']}"
                          for c in entry["comparisons"])
        verdict = entry["verdict"]
        if verdict == "fail":
            message = "; ".join(f"{c['name']}: {c['detail']}" for c in failed)
            if entry["improved"]:
                message = "improved (review and --update-baseline): " + message
            ET.SubElement(case, "failure", message=message, type="regression").text = lines
        elif verdict == "stale":
            message = "; ".join(c["detail"] for c in failed) + " (not compared; review and run --update-baseline)"
            ET.SubElement(case, "failure", type="stale-baseline", message=message).text = lines
        elif verdict == "error":
            error = entry["error"] or {}
            ET.SubElement(case, "error", type=str(error.get("kind", "error")),
                          message=str(error.get("message", ""))).text = error.get("traceback") or error.get("message")
        elif verdict == "new":
            ET.SubElement(case, "skipped", message="new case: no baseline yet (run with --update-baseline)")
        if lines:
            ET.SubElement(case, "system-out").text = lines
    for name in record["missing"]:
        case = ET.SubElement(suite, "testcase", classname=f"smcilc.{suite_name}", name=name, time="0")
        ET.SubElement(case, "skipped", message="missing: the baseline has this case but the suite does not")
    _sanitize(root)
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_junit(path: str | Path, record: dict, timing: dict | None = None) -> Path:
    """Write :func:`junit_xml` atomically; returns the path."""
    return write_text_atomic(path, junit_xml(record, timing))
