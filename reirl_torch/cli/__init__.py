"""The ``reirl`` command line.

    reirl fit racetrack                         # LightningCLI: fit theta, checkpoints, CSV/TensorBoard logs
    reirl fit --config recipes/racetrack.yaml   # the same, by file
    reirl fit racetrack --ckpt_path runs/fit/racetrack/last.ckpt   # resume (continue) the newest fit
    reirl fit racetrack --ckpt_path runs/fit/racetrack/last.ckpt --trainer.max_epochs 40   # train further
    reirl evaluate --ckpt runs/fit/racetrack/last.ckpt   # the paper's metrics of a fitted reward
    reirl recover --ckpt checkpoints/racetrack.ckpt      # PPO on the fitted reward: policy.pt, config.json, recover.json
    reirl recover --ckpt checkpoints/racetrack.ckpt --out my_policy      # the same, into my_policy/
    reirl reproduce racetrack|racetrack_long|gridworld|ball_in_cup|control|locomotion [--seeds S] [--samples 10,20,...] [--out DIR]
        (tabular: [--methods ...] [--features classes|onehot|spatial] [--reirl-optimizer lbfgs|subgradient]
         [--reirl-steps K] [--reirl-step-size A] [--reirl-l2 L] [--hoeffding-delta D])

Every command writes under runs/<command>/<name>/version_<k>/ (a new k per run; runs/<command>/<name>/last
links the newest; with --trainer.default_root_dir D, D/fit/<name>/version_<k>/; evaluate, recover and
reproduce take --out DIR instead) and prints where it wrote. <name> is the recipe (fit), the checkpoint's
run or file name (evaluate, recover: runs/fit/pendulum/last.ckpt -> pendulum) or the benchmark (reproduce).
A run that fails before writing anything leaves no folder behind.
User errors are one line on stderr, `reirl <command>: <message>` (REIRL_TRACEBACK=1 shows the traceback).
"""

from __future__ import annotations

import errno as _errno
import os
import signal
import sys

from reirl_torch.cli.common import known_recipes, recipe_dirs, resolve_recipe
from reirl_torch.cli.evaluate import _evaluate
from reirl_torch.cli.fit import _fit, check_fit_args
from reirl_torch.cli.fit_cli import _Interrupted, check_resume_checkpoint
from reirl_torch.cli.parsers import CKPT_HELP, REPRODUCIBLE, TRUST_HELP, build_parser
from reirl_torch.cli.recover import _recover
from reirl_torch.cli.reproduce import REPRODUCE_OPTIONS, _reproduce, format_normalized_summary
from reirl_torch.errors import UserError

__all__ = ["main", "recipe_dirs", "resolve_recipe", "build_parser", "check_fit_args", "check_resume_checkpoint",
           "format_normalized_summary", "known_recipes", "COMMANDS", "REPRODUCIBLE", "REPRODUCE_OPTIONS", "CKPT_HELP",
           "TRUST_HELP"]

COMMANDS = {"fit": _fit, "evaluate": _evaluate, "recover": _recover, "reproduce": _reproduce}


_USER_OS_ERRORS = {
    _errno.ENOSPC: "the disk is full: free space or write elsewhere (--trainer.default_root_dir DIR / --out DIR)",
    _errno.EDQUOT: "the disk quota is exhausted: free space or write elsewhere (--trainer.default_root_dir DIR / --out DIR)",
    _errno.EACCES: "permission denied: choose a folder you can write (--trainer.default_root_dir DIR / --out DIR)",
    _errno.EPERM: "operation not permitted: choose a folder you can write (--trainer.default_root_dir DIR / --out DIR)",
    _errno.EROFS: "the filesystem is read-only: write elsewhere (--trainer.default_root_dir DIR / --out DIR)",
    _errno.ENOENT: "no such file or folder: check the path",
    _errno.ENOTDIR: "a path component is a file, not a folder: check the path",
    _errno.EISDIR: "a folder is where a file is expected: check the path",
    _errno.EEXIST: "a file is where a folder is expected: give a folder path that is free or a folder",
    _errno.ENAMETOOLONG: "a file or folder name is too long: use a shorter name (--name / --out)",
    _errno.ELOOP: "a symlink on the path leads back to itself: remove the link or use another path",
}


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


class _Terminated(BaseException):
    """SIGTERM outside a fit (a scheduler stopping ``reirl recover`` / ``evaluate`` / ``reproduce``)."""


def _terminated(signum: int, frame: object) -> None:
    raise _Terminated()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``reirl``. A user error (:class:`reirl_torch.validation.UserError`, and ``ValueError`` /
    ``TypeError`` from validation; a disk that is full, read-only or not writable) becomes one line,
    ``reirl <command>: <message>``, on stderr (``SystemExit``, exit status 1). Anything else is a bug: one
    line saying so (exit status 1), its traceback behind ``REIRL_TRACEBACK=1`` (which re-raises every error
    with its traceback). A fit stopped by SIGTERM / Ctrl-C exits 143 / 130 after saying how to resume.
    Argument errors are argparse's / LightningCLI's (exit status 2)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:  # a command is required: the usage, and argparse's status for a missing argument
        print(f"usage: reirl {{{','.join(COMMANDS)}}} ...  (`reirl --help` for more, `reirl fit --help` for a fit)",
              file=sys.stderr)
        return 2
    if argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        raise SystemExit(f"reirl: unknown command {cmd!r}; commands: {', '.join(COMMANDS)}")
    import threading

    # SIGTERM outside a fit (a fit stops at an epoch boundary through Lightning's own handling); restored after
    handle = cmd != "fit" and threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminated) if handle else None
    try:
        return COMMANDS[cmd](rest)
    except (KeyboardInterrupt, _Terminated) as e:  # Ctrl-C / SIGTERM outside a fit: one line, 130 / 143
        if os.environ.get("REIRL_TRACEBACK"):
            raise
        name = "SIGTERM" if isinstance(e, _Terminated) else "SIGINT (Ctrl-C)"
        print(f"reirl {cmd}: stopped by {name}; what it had not written yet is not on disk (rerun the command).",
              file=sys.stderr)
        raise SystemExit(128 + (signal.SIGTERM if isinstance(e, _Terminated) else signal.SIGINT)) from None
    except _Interrupted as e:
        print(f"reirl {cmd}: {e}", file=sys.stderr)
        raise SystemExit(e.status) from None
    except (UserError, ValueError, TypeError) as e:  # user errors: validation's UserError (and ValueError/TypeError)
        if os.environ.get("REIRL_TRACEBACK"):
            raise
        raise SystemExit(f"reirl {cmd}: {_one_line(e)}") from None  # printed as one line on stderr, exit status 1
    except OSError as e:
        if os.environ.get("REIRL_TRACEBACK"):
            raise
        if e.errno in _USER_OS_ERRORS:  # the machine refused a write/read the user asked for
            where = f" {e.filename}" if e.filename else ""
            raise SystemExit(f"reirl {cmd}: cannot write or read{where}: {e.strerror}; {_USER_OS_ERRORS[e.errno]}") from None
        raise SystemExit(f"reirl {cmd}: internal error ({type(e).__name__}: {_one_line(e)}); this is a bug: rerun "
                         "with REIRL_TRACEBACK=1 for the traceback and report it.") from None
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as e:  # noqa: BLE001 - a genuine bug: its traceback is kept behind REIRL_TRACEBACK=1
        if os.environ.get("REIRL_TRACEBACK"):
            raise
        raise SystemExit(f"reirl {cmd}: internal error ({type(e).__name__}: {_one_line(e)}); this is a bug: rerun "
                         "with REIRL_TRACEBACK=1 for the traceback and report it.") from None
    finally:
        if handle:
            signal.signal(signal.SIGTERM, previous)
