"""`python -m satavoid ...` is the `satavoid` command."""

from satavoid.cli import main

raise SystemExit(main())
