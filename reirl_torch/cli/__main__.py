"""``python -m reirl_torch.cli CMD ...`` is ``reirl CMD ...`` (Lightning's DDP launcher re-runs it for the workers)."""

from reirl_torch.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
