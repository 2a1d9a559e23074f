"""``python -m hmhs`` runs the command-line interface (same as the ``hmhs`` script)."""

from hmhs.cli import main

main()
