"""ase-granular: an ASE calculator for 2D soft discs on sheared periodic cells."""
from .calculator import GranularCalculator
from .packing import random_packing

__all__ = ["GranularCalculator", "random_packing"]
__version__ = "0.1.0"
