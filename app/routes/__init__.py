"""One module per API resource, each an ``APIRouter`` (STYLE 8); ``app/main.py`` wires them."""
