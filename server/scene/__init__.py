"""The live 3-D scene: the viser scene (``scene.LabScene``), the feeder that shows the
watched run in it (``feeder``), the pipe that carries a worker's snapshots to the app
(``channel``) and the websocket relay that serves viser through the app's port (``relay``).

viser is imported lazily (``LabScene`` and ``relay`` only): the worker processes import
``channel`` alone.
"""
