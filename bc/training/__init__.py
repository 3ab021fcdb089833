"""Training the GRoQ-LoCO policy: the network, the loss, the trainer and its config.

The public names are exported by :mod:`locodata.bc` (``from locodata.bc import train``).
"""
