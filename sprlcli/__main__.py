"""``python -m sprlcli`` is the ``sprl`` command."""

from sprlcli.cli import main

main()
