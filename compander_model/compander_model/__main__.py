"""``python -m compander_model``: the ``compander-model`` command line (see :mod:`compander_model.cli`)."""

from compander_model.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
