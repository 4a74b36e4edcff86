"""``python -m hexfdi_runtime``: the same command line as ``hexfdi-runtime`` (:mod:`hexfdi_runtime.cli`).

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

import sys

from .cli import main

sys.exit(main())
