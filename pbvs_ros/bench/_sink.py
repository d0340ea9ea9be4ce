"""A node that takes one topic raw, with its MessageInfo, and only counts: the DDS reception floor of
`pbvs bench bag` (the recorder's subscription, executor and main loop, pbvs_ros.nodes._bagnode.run, without the bag).

Usage: python -m pbvs_ros.bench._sink TOPIC TYPE; prints the messages taken when stopped (SIGINT)."""
import sys

from rclpy.qos import QoSProfile, ReliabilityPolicy

from pbvs_ros.nodes._attributed import RETAINED_IMAGE_BUFFER_BYTES
from pbvs_ros.nodes._bagnode import message_class, run
from pbvs_ros.nodes._ros import GuardedNode


class Sink(GuardedNode):
    def __init__(self, topic: str, type_name: str) -> None:
        super().__init__("pbvs_bench_sink")
        self.count = 0
        self.create_attributed_subscription(message_class(type_name), topic, self._on_message,
                                            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True,
                                            retained_bytes=RETAINED_IMAGE_BUFFER_BYTES)

    def _on_message(self, data: bytes, info: dict) -> None:
        self.count += 1

    def destroy_node(self) -> None:
        print(self.count, flush=True)
        super().destroy_node()


if __name__ == "__main__":
    topic, type_name = sys.argv[1:3]
    sys.exit(run(lambda: Sink(topic, type_name), sys.argv[3:]))
