# No Ray: the serial runner drives the same Vehicle/Coordinator objects in one process.
mode: serial
address: ""
