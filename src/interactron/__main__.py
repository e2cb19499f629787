"""`python -m interactron` runs the command line."""

from interactron.cli import main

main()
