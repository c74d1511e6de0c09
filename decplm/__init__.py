"""decplm: decentralized pinch-lift-move for teams of quadrupeds with arms, on Warp + Newton.

Layers import one way: ``decplm.train -> decplm.sim -> decplm.kernels``. ``decplm.usd`` authors USD with
``pxr`` only and is used by ``decplm.sim``.
"""

__version__ = "0.1.0"
