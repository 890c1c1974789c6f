# Where the D435i sits on the base (capture.mount; docs/recordings.md): its optical frame
# (x right, y down, z forward) in the base frame (x forward, y left, z up, on the floor).
# Measure yours: depth is aligned to colour, so the optical frame is the colour imager's.
translation_m: [0.10, 0.0, 1.30]   # 10 cm ahead of the base centre, 1.3 m above the floor
yaw_deg: 0.0                       # heading of the optical axis from the base's +x
tilt_deg: 15.0                     # downward tilt
