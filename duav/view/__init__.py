"""See a duav graph in Foxglove: duav messages converted to Foxglove messages (live or to MCAP).

* :mod:`duav.view.convert` -- the pure conversion (duav message -> Foxglove messages), no I/O;
* :mod:`duav.view.sink` -- the Foxglove channels (one SDK context) a server or an MCAP writer
  reads;
* :mod:`duav.view.export` -- a duav recording -> a Foxglove-readable MCAP;
* :mod:`duav.view.wsclient` -- a Foxglove WebSocket protocol client (tests, benchmark);
* ``python -m duav.view --connect tcp/ROBOT:7447`` -- the live view from a laptop.

``docs/foxglove.md`` has the channels, frames and the layout.
"""
