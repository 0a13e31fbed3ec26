"""Tests of `codec.live`: live calls over real sockets on 127.0.0.1, their bounds, keys, loss and signals."""
