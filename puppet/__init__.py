"""The puppet (display side): characters and, later, their renderer.

Nothing in this package imports the vision code (``lipcap.host``,
``lipcap.calibration``): a display machine needs only this package, the
character file and the link.
"""
