"""``python -m flexrl_app.viewer --data DIR``: the viewer alone, for a quick look."""

from flexrl_app.viewer.core import main

main()
