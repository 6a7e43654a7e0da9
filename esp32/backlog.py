"""The bounded backlog between the UART and the database: it survives outages and counts its drops.

Entries are ``(run, packed_sample)``. :meth:`take` lends the oldest entries to one send;
:meth:`done` forgets them after the database acknowledged them, :meth:`retry` puts them back
in front after a failure. The capacity counts the lent entries too, so memory never exceeds
``capacity`` samples. When full, the oldest entry *not lent out* is dropped and counted: the
newest samples (the live view) always get through, and ``dropped`` is exact.
"""


class Backlog:
    def __init__(self, capacity, batch_max):
        if batch_max < 1 or capacity <= batch_max:
            raise ValueError("backlog capacity must be larger than the batch size")
        self.capacity = capacity
        self.batch_max = batch_max
        self._queue = []      # oldest first
        self._head = 0        # index of the oldest entry still queued
        self._lent = []
        self.dropped = 0
        self.accepted = 0

    def __len__(self):
        return len(self._queue) - self._head + len(self._lent)

    def queued(self):
        return len(self._queue) - self._head

    def push(self, run, packed):
        if len(self) >= self.capacity:
            self._head += 1          # capacity > batch_max, so a queued entry always exists here
            self.dropped += 1
        self._queue.append((run, packed))
        self.accepted += 1
        if self._head > 64 and self._head * 2 > len(self._queue):
            self._queue = self._queue[self._head:]
            self._head = 0

    def take(self):
        """Lend up to ``batch_max`` oldest entries to a send (nothing if a send is in flight)."""
        if self._lent:
            return []
        n = min(self.batch_max, self.queued())
        self._lent = self._queue[self._head:self._head + n]
        self._head += n
        return self._lent

    def done(self):
        """The lent entries reached the database."""
        n = len(self._lent)
        self._lent = []
        return n

    def retry(self):
        """The send failed: the lent entries go back in front (the oldest drop first if full)."""
        lent, self._lent = self._lent, []
        self._queue = lent + self._queue[self._head:]
        self._head = 0
        while len(self) > self.capacity:
            self._head += 1
            self.dropped += 1
