"""mjxplan: contact planning for Unitree Go2 on stepping stones, verified in MuJoCo MJX."""

__version__ = "0.1.0"
