# EvenNICER-SLAM at tau = 5 on a synthetic scene (synthetic/evennicer_tau5) with the faithful
# event loss (events/faithful.yaml): the authors' published code as it ran, its bugs included,
# among them the current frame's GT depth placing the event-render samples on event-only frames
# (render_depth: gt). The event preset comes last, so its keys win over the scene preset's.
# `evennicer run synthetic/evennicer_tau5_faithful --set data.path=DATA/room0 --out runs/room0_f5`
inherit_from: [evennicer_tau5.yaml, events/faithful.yaml]
