"""``reirl fit``'s checks before any framework loads: what they refuse (names, simple types, recipe keys,
missing files) and what they leave to LightningCLI (values they cannot type, nested specs, shipped files)."""

from __future__ import annotations

import pytest

from reirl_torch.cli.precheck import precheck_fit_argv, signature_of
from reirl_torch.errors import MissingFileError, UserError


def test_signatures_are_read_from_the_source():
    assert {"features", "l2", "optimizer"} <= set(signature_of("model"))
    assert {"env", "demos_path", "num_samples"} <= set(signature_of("data"))
    assert signature_of("trainer")["max_epochs"][0] == "Optional[int]"


@pytest.mark.parametrize("argv", [
    ["--model.l2", "1e-3"],                                   # a float YAML reads as a string
    ["--trainer.devices", "2"], ["--trainer.accelerator", "cpu"],
    ["--model.features.init_args.degree", "1"],               # nested spec entries: LightningCLI's
    ["--data.demos_path", "package://reirl_torch/data/cartpole_demos.pt"], ["--data.demos_path", "minari:a/b-v0"],
    ["--trainer.max_epochs=5", "--seed_everything", "3"], ["--model.trusted_modules+", "x"],
    ["--ckpt_path", "last"],                                  # a name Lightning resolves itself
])
def test_what_lightningcli_would_accept_passes(argv):
    precheck_fit_argv(argv)


def test_unknown_names_exit_2_with_the_closest_one(capsys):
    for argv, near in ((["--model.lrr", "1"], "--model.lr"), (["--modle.lr", "1"], "--model.lr"),
                       (["--data.num_sample", "5"], "--data.num_samples")):
        with pytest.raises(SystemExit) as e:
            precheck_fit_argv(argv)
        assert e.value.code == 2 and f"did you mean {near}?" in capsys.readouterr().err


def test_wrong_types_recipe_keys_and_missing_files_are_user_errors(tmp_path):
    with pytest.raises(UserError, match=r"--data.num_samples 'many' is invalid: it must be int"):
        precheck_fit_argv(["--data.num_samples", "many"])
    with pytest.raises(UserError, match=r"--trainer.enable_progress_bar 'maybe' is invalid"):
        precheck_fit_argv(["--trainer.enable_progress_bar", "maybe"])
    recipe = tmp_path / "mine.yaml"
    recipe.write_text("model:\n  l2: 1.0\ndata:\n  env: racetrack\n  num_sample: 10\n")
    with pytest.raises(SystemExit):  # a misspelt key in the file: named with the file
        precheck_fit_argv(["--config", str(recipe)])
    recipe.write_text("modle:\n  l2: 1.0\n")
    with pytest.raises(UserError, match="unknown top-level key 'modle'; did you mean 'model'"):
        precheck_fit_argv(["--config", str(recipe)])
    recipe.write_text("data:\n  env: racetrack\n  demos_path: gone.pt\n")
    with pytest.raises(MissingFileError, match="demonstration file gone.pt does not exist"):
        precheck_fit_argv(["--config", str(recipe)])
    precheck_fit_argv(["--config", str(recipe)], check_files=False)
    with pytest.raises(MissingFileError, match="--ckpt_path runs/x/last.ckpt does not exist"):
        precheck_fit_argv(["--ckpt_path", "runs/x/last.ckpt"])
