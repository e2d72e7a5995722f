"""usv-nmpc: learned USV dynamics and real-time acados NMPC for the Clearpath Heron."""

__version__ = "0.1.0"
