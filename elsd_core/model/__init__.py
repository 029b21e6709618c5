"""The ELSD network: backbones, heads and the one model definition (``elsd.ELSD``)."""
