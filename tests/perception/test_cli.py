"""`cavshield perception ...` smoke tests and clear errors."""

import json
import subprocess
import sys

from cavshield.cli import main


def test_generate_train_prune_evaluate_smoke(tmp_path, capsys):
    """The four sub-commands run end to end on tiny data and write their files."""
    data = tmp_path / "d.npz"
    assert main(["perception", "generate", "--out", str(data), "--frames", "2", "--seed", "3", "--no-progress"]) == 0
    assert data.is_file()
    lanes, det, pruned = tmp_path / "l.pt", tmp_path / "d.pt", tmp_path / "p.pt"
    for model, out in (("lanes", lanes), ("detector", det)):
        train = ["perception", "train", "--model", model, "--data", str(data), "--out", str(out), "--epochs", "1"]
        assert main([*train, "--no-progress"]) == 0
    assert (
        main(
            [
                "perception",
                "prune",
                "--detector",
                str(det),
                "--data",
                str(data),
                "--out",
                str(pruned),
                "--admm-epochs",
                "1",
                "--finetune-epochs",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    lanes_pruned = tmp_path / "lp.pt"
    prune_lanes = ["perception", "prune", "--lanes", str(lanes), "--data", str(data), "--out", str(lanes_pruned)]
    assert main([*prune_lanes, "--admm-epochs", "1", "--finetune-epochs", "1", "--no-progress"]) == 0
    assert "hidden" in capsys.readouterr().out and lanes_pruned.is_file()
    out = tmp_path / "r.json"
    evaluate = ["perception", "evaluate", "--lanes", str(lanes_pruned), "--detector", str(pruned), "--data", str(data)]
    assert main([*evaluate, "--json", str(out), "--no-progress"]) == 0
    # A 1-epoch model detects nothing: no errors can be measured, which --bounds reports clearly.
    assert main([*evaluate, "--bounds", str(tmp_path / "b.json"), "--no-progress"]) in (0, 2)
    result = json.loads(out.read_text())
    assert {"lane_accuracy", "detection_ap", "fusion"} <= set(result)
    assert "lane accuracy" in capsys.readouterr().out


def test_clear_errors(tmp_path, capsys):
    """Bad paths and models of the wrong kind exit with status 2 and an `error:` line."""
    assert main(["perception", "evaluate", "--detector", str(tmp_path / "missing.pt")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["perception", "generate", "--out", str(tmp_path / "no" / "x.npz"), "--frames", "1"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["perception", "generate", "--out", str(tmp_path / "x.npz"), "--sensors", "radar"]) == 2
    bogus = tmp_path / "bogus.npz"
    bogus.write_bytes(b"nope")
    assert main(["perception", "train", "--model", "lanes", "--data", str(bogus), "--out", str(tmp_path / "m.pt")]) == 2
    assert "not a perception data set" in capsys.readouterr().err


def test_console_script_help():
    """`python -m cavshield.cli perception --help` lists the four actions."""
    r = subprocess.run([sys.executable, "-m", "cavshield.cli", "perception", "--help"], capture_output=True, text=True)
    assert r.returncode == 0
    assert all(a in r.stdout for a in ("generate", "train", "prune", "evaluate"))


def test_count_flags_are_checked_under_their_names(tmp_path, capsys):
    """A count below its least value (or a keep ratio outside (0, 1]) exits 2 with the flag named."""
    out = str(tmp_path / "m.pt")
    for argv, flag in (
        (["train", "--model", "lanes", "--out", out, "--epochs", "0"], "--epochs"),
        (["train", "--model", "lanes", "--out", out, "--threads", "0"], "--threads"),
        (["prune", "--detector", out, "--out", out, "--keep-ratio", "1.5"], "--keep-ratio"),
        (["prune", "--detector", out, "--out", out, "--admm-epochs", "-1"], "--admm-epochs"),
        (["generate", "--out", str(tmp_path / "d.npz"), "--frames", "0"], "--frames"),
    ):
        assert main(["perception", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert flag in err and "Config" not in err, (argv, err)
