"""Write recorded, serialized ROS 2 messages into a rosbag2 in MCAP (via the rosbags library)."""

from pathlib import Path
import shutil

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores


def write_mcap(path, records, topic_types):
    """
    Write a rosbag2 directory with one MCAP file that ``ros2 bag`` and Foxglove can open.

    :param path: bag directory to create (replaced if it exists)
    :param records: iterable of ``(topic, log_time_ns, cdr_bytes)`` in time order
    :param topic_types: ``{topic: 'pkg/msg/Type'}`` for every recorded topic
    :return: the number of messages written
    """
    path = Path(path)
    if path.exists():
        shutil.rmtree(path)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    count = 0
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=typestore)
                       for topic, msgtype in topic_types.items()}
        for topic, log_time_ns, data in records:
            writer.write(connections[topic], int(log_time_ns), bytes(data))
            count += 1
    return count
