"""Damaged session files: `labctl replay --json` and `labctl report` give one line naming the
file (and the dataset) and exit 2, or use the intact part and say what is wrong; never a
traceback. Every damaged file is a copy of a real `labctl sim --out` session (conftest's
short_session) damaged here."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from labctl.cli import main
from labctl.recording import schema as S


def _set_snapshot(f, name: str, data: bytes, fix_checksum: bool = True) -> None:
    cfg = f[S.CONFIG]
    attrs = dict(cfg[name].attrs)
    del cfg[name]
    ds = cfg.create_dataset(name, data=np.frombuffer(data, dtype=np.uint8))
    for k, v in attrs.items():
        ds.attrs[k] = v
    if fix_checksum:
        ds.attrs["sha256"] = hashlib.sha256(data).hexdigest()


def _reshape(f, path: str, shape_tail: tuple[int, ...]) -> None:
    ds = f[path]
    dtype = ds.dtype
    n = ds.shape[0]
    del f[path]
    f.create_dataset(path, shape=(n, *shape_tail), dtype=dtype)


def _damage(kind: str, f) -> None:
    sess = f[S.SESSION]
    if kind == "no_ticks_complete":
        del sess[S.TICKS_COMPLETE]
    elif kind == "ticks_complete_negative":
        sess[S.TICKS_COMPLETE][()] = -5
    elif kind == "ticks_complete_huge":
        sess[S.TICKS_COMPLETE][()] = 10**9
    elif kind == "no_mask_stream":
        del f[S.STREAMS]["mask"]
    elif kind == "no_visible_stream":
        del f[S.STREAMS]["visible"]
    elif kind == "no_lit_field":
        del f[S.TICKS]["lit"]
    elif kind == "lit_reshaped":
        _reshape(f, f"{S.TICKS}/lit", (3,))
    elif kind == "t_loop_reshaped":
        _reshape(f, f"{S.TICKS}/t_loop_s", (2,))
    elif kind == "frames_reshaped":
        _reshape(f, f"{S.STREAMS}/visible/{S.FRAMES}", (10, 10))
    elif kind == "protocol_not_yaml":
        _set_snapshot(f, "protocol", b"protocol: [unclosed\n")
    elif kind == "protocol_extra_key":
        text = f[S.CONFIG]["protocol"][()].tobytes() + b"\nsurprise: 1\n"
        _set_snapshot(f, "protocol", text)
    elif kind == "protocol_bad_checksum":
        _set_snapshot(f, "protocol", b"protocol: x\n", fix_checksum=False)
    elif kind == "pipeline_not_json":
        _set_snapshot(f, "pipeline", b"{\"version\": 1, ")
    elif kind == "pipeline_extra_key":
        cfg = json.loads(f[S.CONFIG]["pipeline"][()].tobytes())
        cfg["geometry"]["colour"] = "red"
        _set_snapshot(f, "pipeline", json.dumps(cfg).encode())
    elif kind == "pipeline_not_mapping":
        _set_snapshot(f, "pipeline", b"[1, 2]")
    else:
        raise AssertionError(kind)


H5_KINDS = ["no_ticks_complete", "ticks_complete_negative", "ticks_complete_huge", "no_mask_stream",
            "no_visible_stream", "no_lit_field", "lit_reshaped", "t_loop_reshaped", "frames_reshaped",
            "protocol_not_yaml", "protocol_extra_key", "protocol_bad_checksum", "pipeline_not_json",
            "pipeline_extra_key", "pipeline_not_mapping"]


def _make(short_session: Path, tmp_path: Path, kind: str) -> Path:
    bad = tmp_path / f"{kind}.h5"
    if kind.startswith("truncated_"):
        bad.write_bytes(short_session.read_bytes()[:int(kind.split("_")[1])])
    else:
        shutil.copy(short_session, bad)
        with h5py.File(bad, "r+") as f:
            _damage(kind, f)
    return bad


def _check(code: int, err: str, bad: Path, ok_codes=(0, 2)) -> None:
    assert code in ok_codes, err
    assert "Traceback" not in err
    if code == 2:
        lines = [ln for ln in err.splitlines() if ln.startswith("labctl: error")]
        assert len(lines) == 1 and str(bad) in lines[0], err


@pytest.mark.parametrize("kind", ["truncated_512", "truncated_4096", *H5_KINDS])
def test_replay_of_a_damaged_session_is_one_line_or_replays_the_intact_part(short_session, tmp_path, kind, capsys):
    bad = _make(short_session, tmp_path, kind)
    code = main(["replay", str(bad), "--json", "--quiet"])
    cap = capsys.readouterr()
    readable = {"ticks_complete_huge": "ticks_complete is 1000000000", "no_mask_stream": "no mask stream"}
    _check(code, cap.err, bad, (0, 1) if kind in readable else (2,))
    if kind in readable:  # the intact part replays, and what is wrong is said, not swallowed
        report = json.loads(cap.out)
        assert any(readable[kind] in n for n in report["notes"]), report["notes"]


@pytest.mark.parametrize("kind", ["truncated_512", "truncated_4096", *H5_KINDS])
def test_report_of_a_damaged_session_is_one_line_or_reports_the_intact_part(short_session, tmp_path, kind, capsys):
    bad = _make(short_session, tmp_path, kind)
    code = main(["report", str(bad), "--out", str(tmp_path / "rep"), "--no-movie", "--json"])
    cap = capsys.readouterr()
    _check(code, cap.err, bad)
    if kind == "ticks_complete_huge":
        assert "ticks_complete is 1000000000" in cap.err


def test_report_without_the_movie_still_finds_a_zeroed_frame(short_session, tmp_path, capsys):
    bad = tmp_path / "zeroed.h5"
    shutil.copy(short_session, bad)
    with h5py.File(bad, "r") as f:
        info = f[S.STREAMS]["visible"][S.FRAMES].id.get_chunk_info(0)
    with open(bad, "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(bytes(info.size))
    code = main(["report", str(bad), "--out", str(tmp_path / "rep"), "--no-movie", "--json"])
    cap = capsys.readouterr()
    assert code == 0 and "stream 'visible' frame 0 is unreadable" in cap.err, cap.err


@pytest.mark.parametrize("item, code", [("control.hysteresis_k=1e-1", 0), ("control.hysteresis_k=abc", 2),
                                        ("control.hysteresis_k=-5", 2), ("control.power=-1", 2),
                                        ("control.mirror=maybe", 2), ("tracking.stations=abc", 2)])
def test_replay_overrides_get_the_limits_of_the_file(short_session, item, code, capsys):
    got = main(["replay", str(short_session), "--json", "--quiet", "--set", item])
    cap = capsys.readouterr()
    assert got == code and "Traceback" not in cap.err, cap.err
    if code == 2:
        assert cap.err.count("\n") == 1 and item.split("=")[0].split(".")[1] in cap.err, cap.err
    else:
        assert json.loads(cap.out)["overrides"] == [item]
