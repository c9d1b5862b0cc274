"""The REST API, one module per resource, each a module-level ``APIRouter`` whose routes get
the lab's parts (store, maps, run manager, scene feeder) from ``app.state`` through the
dependencies of ``deps``: ``lab`` (health, kinds), ``maps`` (maps and the editor's map
routes), ``runs``, ``scene``, ``demo`` (the teaching demo). ``soda_lab.app.create_app`` wires
them; errors are ``soda_lab.errors.ApiError``.
"""
