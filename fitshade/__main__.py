"""`python -m fitshade`: the same as the `fitshade` command."""

from .cli import main

raise SystemExit(main())
