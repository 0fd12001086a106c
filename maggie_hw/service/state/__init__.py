"""The service's state directory: its layout, its lock, the journal and the store it replays,
the decision log, retention, and opening it all at start.

Everything a robot keeps across its lives is written and read here, and nowhere else: a
module above this room asks for a store or a log, never for a file name.
"""
