"""``python -m kinegrasp_cli``: the ``kinegrasp`` command line."""

from .cli import main

if __name__ == "__main__":
    main()
