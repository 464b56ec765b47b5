rig: gearbox
bus:
  interface: virtual
    channel: oops
