"""Host-side vision steps of lipcap (paper section 2.2) and the calibration they read.

Coordinate convention everywhere in this package: an image is an
``(H, W, 3)`` ``uint8`` array in **BGR** channel order (what the OAK's
``BGR888i`` frames and ``cv2.imread`` give); a point is ``(x, y)`` with
``x`` the column and ``y`` the row, pixel centres at integers, so pixel
``(c, r)`` covers ``[c - 0.5, c + 0.5] × [r - 0.5, r + 0.5]``.
"""
