"""The cell's bus over Eclipse Zenoh: sessions from the cell config (:mod:`.session`), key
expressions (:mod:`.keys`), JSON payloads validated against ``schemas/bus-*.schema.json``
(:mod:`.codec`), the driver on the bus (:mod:`.driver_node`), the kernel's view of a driver
across the bus (:mod:`.remote_driver`), the operator's client (:mod:`.remote`) and execution
logs to MCAP (:mod:`.log`).
"""
