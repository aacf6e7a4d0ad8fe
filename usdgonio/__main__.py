"""``python -m usdgonio``: the same command line as the ``usdgonio`` console script."""

from .cli import main

if __name__ == "__main__":
    main()
