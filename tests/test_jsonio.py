"""The one bounded JSON reader (jaxpalp.jsonio) and every file reader that goes through
it: hostile documents (deep nesting, NaN / Infinity, overflowing floats, long integers,
oversized files, not UTF-8) get a named ValueError, and a CLI exits 2 with it."""

import json
import math
import warnings

import numpy as np
import pytest

import jaxpalp.cli.process as process_cli
from hw.runlog import RunLog, RunLogWarning, read_log
from jaxpalp import jsonio
from jaxpalp.cli import main
from jaxpalp.io import load_tables
from jaxpalp.jsonio import JSONBoundsError, loads, read_json
from jaxpalp.lab.calibration_plan import load_plan
from jaxpalp.lab.phantom_map import load_map
from models.site import load_site_fit

DEEP = "[" * 100_000 + "]" * 100_000


def _random_doc(rng, depth=0):
    kind = rng.integers(6 if depth < 5 else 4)
    if kind == 0:
        return float(rng.normal() * 10.0 ** rng.integers(-5, 5))
    if kind == 1:
        return int(rng.integers(-10**9, 10**9))
    if kind == 2:
        return "".join(rng.choice(list("abc é\"\\\n{}[]"), rng.integers(0, 8)))
    if kind == 3:
        return [None, True, False][rng.integers(3)]
    if kind == 4:
        return [_random_doc(rng, depth + 1) for _ in range(rng.integers(0, 4))]
    return {f"k{i}": _random_doc(rng, depth + 1) for i in range(rng.integers(0, 4))}


def test_documents_within_the_bounds_parse_as_the_standard_library_does():
    rng = np.random.default_rng(0)
    for _ in range(200):
        text = json.dumps(_random_doc(rng))
        assert loads(text) == json.loads(text)
        assert loads(text.encode()) == json.loads(text)


@pytest.mark.parametrize("text,kw,match", [
    (DEEP, {}, "doc: expected JSON nested at most 32 deep"),
    ("[" * 33 + "]" * 33, {}, "nested at most 32 deep"),
    ('{"a": [[[1]]]}', {"max_depth": 3}, "nested at most 3 deep"),
    ('{"a": NaN}', {}, "expected finite numbers, got NaN"),
    ('[Infinity]', {}, "expected finite numbers, got Infinity"),
    ('[-Infinity]', {}, "expected finite numbers, got -Infinity"),
    ('[1e400]', {}, "expected finite numbers, got a literal beyond the float range"),
    ('[' + "9" * 25 + ']', {"max_int_digits": 20}, "integers of at most 20 digits, got one of 25"),
    ('[' + "9" * 5000 + ']', {}, "doc: expected JSON"),
    ('[1, 2, 3]', {"max_bytes": 8}, "doc: expected at most 8 bytes, got 9"),
    ('{"a": 1', {}, "doc: expected JSON"),
    (b'{"a": "\xff"}', {}, "doc: expected UTF-8 JSON"),
])
def test_hostile_documents_are_named(text, kw, match):
    with pytest.raises(JSONBoundsError, match=match):
        loads(text, "doc", **kw)


def test_a_file_over_the_size_bound_is_refused_before_it_is_read(tmp_path, monkeypatch):
    p = tmp_path / "big.json"
    p.write_text(json.dumps({"a": list(range(100))}))
    monkeypatch.setattr(jsonio, "MAX_FILE_BYTES", 64)
    with pytest.raises(JSONBoundsError, match=r"big.json: expected at most 64 bytes, got \d+"):
        read_json(p)
    assert read_json(p, max_bytes=10_000) == {"a": list(range(100))}


@pytest.fixture
def deep_file(tmp_path):
    p = tmp_path / "hostile.json"
    p.write_text(DEEP)
    return p


@pytest.mark.parametrize("reader", [load_map, load_plan, load_site_fit, load_tables],
                         ids=["phantom_map", "plan", "site_effect", "sensor_tables"])
def test_every_file_reader_names_the_deep_file(deep_file, reader):
    with pytest.raises(ValueError, match="hostile.json.*nested at most 32 deep"):
        reader(deep_file)


def test_population_file_is_bounded(deep_file):
    from fitting.transfer.population import load_population

    with pytest.raises(ValueError, match="nested at most 32 deep"):
        load_population(deep_file)


def test_cli_dry_run_on_a_deep_phantom_map_exits_2(deep_file, capsys):
    assert main(["calibrate", "--phantom", str(deep_file), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "hostile.json: expected JSON nested at most 32 deep" in err
    assert "Traceback" not in err


def test_cli_calibrate_plan_file_with_nan_exits_2(tmp_path, capsys):
    p = tmp_path / "plan.json"
    p.write_text('{"schema": "jaxpalp.calibration_plan", "n": NaN}')
    assert main(["calibrate", "--plan", str(p), "--dry-run"]) == 2
    assert "expected finite numbers, got NaN" in capsys.readouterr().err


def _log(tmp_path):
    d = tmp_path / "log"
    with RunLog.create(d, {"options": {}}) as log:
        log.append({"type": "resume", "time_unix_s": 0.0, "sweeps": 0})
    return d


def test_run_log_header_pending_and_records_are_bounded(tmp_path):
    d = _log(tmp_path)
    header = (d / "session.json").read_text()
    (d / "session.json").write_text(DEEP)
    with pytest.raises(ValueError, match="session.json: expected JSON nested at most 32 deep"):
        read_log(d)
    (d / "session.json").write_text(header)
    # a hostile last line is discarded as a torn record; in the middle it is corruption
    records = d / "records.jsonl"
    good = records.read_bytes()
    records.write_bytes(good + DEEP.encode() + b"\n")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        _, recs, _ = read_log(d)
    assert len(recs) == 1 and any(issubclass(x.category, RunLogWarning) for x in w)
    records.write_bytes(good + b'{"type": NaN}\n' + good)
    with pytest.raises(ValueError, match="line 2: record: expected finite numbers, got NaN"):
        read_log(d)
    records.write_bytes(good)
    (d / "pending.json").write_text('{"sequence": 1e400}')
    with RunLog.open(d) as log, pytest.raises(ValueError, match="pending.json: expected "
                                              "finite numbers"):
        log.pending()


def test_labels_csv_is_bounded(tmp_path, monkeypatch):
    p = tmp_path / "labels.csv"
    p.write_text("recording,depth_mm\n" + "a" * 200_000 + ",2\n")
    with pytest.raises(ValueError, match="labels.csv: expected a UTF-8 CSV file"):
        process_cli.read_labels(p)
    p.write_bytes(b"recording,depth_mm\n\xff\xfe,2\n")
    with pytest.raises(ValueError, match="labels.csv: expected a UTF-8 CSV file"):
        process_cli.read_labels(p)
    monkeypatch.setattr(process_cli, "MAX_FILE_BYTES", 10)
    with pytest.raises(ValueError, match=r"labels.csv: expected at most 10 bytes"):
        process_cli.read_labels(p)


def test_the_wire_keeps_its_own_tighter_bounds():
    from hw.zmq.protocol import WireError, parse_header

    with pytest.raises(WireError, match="header: expected JSON nested at most 16 deep"):
        parse_header(DEEP.encode())
    with pytest.raises(WireError, match="header: expected a UTF-8 JSON object"):
        parse_header(b"\x00garbage")
    assert math.isclose(parse_header(b'{"v": 1.5}')["v"], 1.5)
