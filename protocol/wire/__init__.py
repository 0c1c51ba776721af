"""Wire schemas: what travels between the processes on zenoh.

* :mod:`protocol.wire.obstacles`: the obstacle scene (msgpack), versioned.
* :mod:`protocol.wire.feed_description`: the feed's self-description, answered
  on its queryable.
* :mod:`protocol.wire.keys`: every zenoh key expression.
"""
