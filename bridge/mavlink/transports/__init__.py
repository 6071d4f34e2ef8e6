"""Byte transports of the MAVLink links, one module per scheme family (registered in bridge.mavlink.endpoint).

Each transport module exports a transport object with ``address`` ("HOST:PORT" or "DEVICE:BAUD": how
the text after its scheme reads), ``datagram`` (True when a read is one whole datagram), ``connection``
(True when the server learns of a client by its connection, as TCP's accept; False when by its first bytes),
``serves`` and ``connects`` (which sides it can be),
``serve(endpoint)`` (the simulator's side: a server with ``poll``/``send``/``fds``/``close``, ``fds()`` the
descriptors or sockets its owner selects on) and
``connect(endpoint)`` (the client's side: a socket-like stream with ``recv``/``send``/``sendall``/
``setblocking``/``fileno``/``close``). They move bytes only; the MAVLink codec is bridge.mavlink.codec.
"""
