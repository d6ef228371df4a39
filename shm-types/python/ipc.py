"""What the Python clients share: where the daemon's iceoryx2 files are (`--root`,
`--prefix`: its `[ipc]`) and the request-response pattern of docs/io.md, "Services": send
the request, notify the service's "requested" event so the daemon answers at once, and sleep
on its "answered" event until the reply is there."""

import time

import iceoryx2 as iox2


def placement_arguments(parser):
    """Adds --root, --prefix (the daemon's `[ipc]`) and --timeout (s) to `parser`."""
    parser.add_argument("--root", default="/run/ecoself/iceoryx2")
    parser.add_argument("--prefix", default="ecoself_")
    parser.add_argument("--timeout", type=float, default=5.0)


def node(args):
    """An iceoryx2 node at the placement `args` name."""
    config = iox2.config.default()
    root = args.root if args.root.endswith("/") else args.root + "/"
    config.global_cfg.root_path = iox2.Path.new(root)
    config.global_cfg.prefix = iox2.FileName.new(args.prefix)
    return iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)


class Requester:
    """A client of one request-response service that signals its requests and sleeps until
    they are answered."""

    def __init__(self, node, service, request_type, reply_type, requested, answered):
        self.reply_type = reply_type
        self.client = (
            node.service_builder(iox2.ServiceName.new(service))
            .request_response(request_type, reply_type)
            .open()
            .client_builder()
            .create()
        )
        event = lambda name: node.service_builder(iox2.ServiceName.new(name)).event().open()
        self.requested = event(requested).notifier_builder().create()
        # Created before the first request, so no "answered" signal is missed.
        self.answered = event(answered).listener_builder().create()

    def ask(self, request, timeout):
        """The reply to `request`, or None after `timeout` seconds."""
        deadline = time.monotonic() + timeout
        pending = self.client.send_copy(request)
        self.requested.notify()
        while True:
            response = pending.receive()
            if response is not None:
                return self.reply_type.from_buffer_copy(response.payload().contents)
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.answered.timed_wait(iox2.Duration.from_secs_f64(left))
