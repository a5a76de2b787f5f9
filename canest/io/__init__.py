"""Frame sources and sinks: logs in and out (`candump`, `logs`), frames as arrays (`frames`).

`canest.io.candump` is the one place canest reads candump text: its line rules, read a block
of lines at a time into arrays (`CandumpBlocks`, what the replay takes) or frame by frame
(`CandumpReader`). `canest.io.logs` reads any other format python-can knows, and writes the
estimate frames to a log by suffix.
"""
