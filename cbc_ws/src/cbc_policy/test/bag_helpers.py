"""Bags made from other bags, for the tests of this package."""

from cbc_sim.bag import BagWriter, open_bag


def copy_ground_truth(bag, out_path, keep=lambda k: True) -> None:
    """A bag of `bag`'s /swarm/ground_truth messages (only) whose index k satisfies keep(k)."""
    reader = open_bag(bag)
    try:
        conns = [c for c in reader.connections if c.topic == "/swarm/ground_truth"]
        with BagWriter(out_path) as out:
            for k, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
                if keep(k):
                    out.write_raw(conn.topic, conn.msgtype, t, raw)
    finally:
        reader.close()
