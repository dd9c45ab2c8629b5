"""``phri export SESSION_ID --out DIR``: a stored session's JSON, CSV and PDF report, offline."""

from __future__ import annotations

import csv
import io
import json

import pytest

from server import cli
from tests.test_reports_api import client, login, stored_session  # noqa: F401  (the fixture)


def test_export_writes_json_csv_and_report(client, tmp_path, monkeypatch) -> None:  # noqa: F811
    stored = stored_session(client, login(client, "alice"))
    sid = stored["session_id"]
    settings = client.app.state.settings
    monkeypatch.setenv("PHRI_DATA_DIR", str(settings.data_dir))
    monkeypatch.setenv("PHRI_DATABASE_URL", settings.resolved_database_url())
    out = tmp_path / "export"
    assert cli.main(["export", str(sid), "--out", str(out)]) == 0
    doc = json.loads((out / f"session-{sid}.json").read_text())
    assert doc["id"] == sid and len(doc["iterations"]) == 4
    first = doc["iterations"][0]
    assert len(first["traces"]["t_s"]) == len(stored["synthetic"]["iterations"][0]["traces"]["t_s"])
    rows = list(csv.DictReader(io.StringIO((out / f"session-{sid}.csv").read_text())))
    assert [int(r["index"]) for r in rows] == [1, 2, 3, 4]
    assert (out / f"session-{sid}-report.pdf").read_bytes().startswith(b"%PDF")


def test_export_of_an_unknown_session_fails_clearly(client, tmp_path, monkeypatch, capsys) -> None:  # noqa: F811
    settings = client.app.state.settings
    monkeypatch.setenv("PHRI_DATA_DIR", str(settings.data_dir))
    monkeypatch.setenv("PHRI_DATABASE_URL", settings.resolved_database_url())
    assert cli.main(["export", "999", "--out", str(tmp_path / "x")]) == 2
    assert "no session 999" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["export", "--out", str(tmp_path)])  # the id is required
