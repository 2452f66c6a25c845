"""``python -m dlnet_cli`` (also what ``torchrun -m dlnet_cli train ...`` runs)."""

from dlnet_cli.cli.app import main

if __name__ == "__main__":
    main()
