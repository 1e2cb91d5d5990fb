#!/usr/bin/env python3
"""A loopback server speaking Ollama's `POST /api/chat` wire format (stream=false), for the
interop check of a patrol judged by a VLM: no model runs here, so this stands in for Ollama
the way the Rust tests' `tests::vlm_server` does.

It refuses what a real Ollama refuses (other paths 404, other methods 405, a request without a
model, a user message with text and base64 images, or stream=false: 400) and answers the rest
as models do, alternately in a JSON code fence and in the paper's Python-style dict.

  ollama_loopback.py PORT    serves until killed; prints the requests it answered on exit
"""
import base64
import binascii
import json
import signal
import sys
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

ANSWERS = ['```json\n{"is_new_object": true}\n```', "{'is_new_object': False}"]
answered = 0


def bad_request(msg):
    if msg.get("role") != "user" or not isinstance(msg.get("content"), str):
        return "invalid message"
    images = msg.get("images")
    if not isinstance(images, list) or not images:
        return "invalid message"
    for i in images:
        try:
            base64.b64decode(i, validate=True)
        except (binascii.Error, TypeError):
            return "invalid image data"
    return None


class Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def reply(self, status, body):
        data = json.dumps(body).encode() if not isinstance(body, bytes) else body
        self.send_response(status)
        self.send_header("Content-Type", "application/json; charset=utf-8")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self):
        self.reply(405 if self.path == "/api/chat" else 404, {"error": "method not allowed"})

    def do_POST(self):
        global answered
        n = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(n)
        if self.path != "/api/chat":
            return self.reply(404, b"404 page not found")
        try:
            req = json.loads(raw)
        except ValueError:
            return self.reply(400, {"error": "invalid JSON"})
        if not isinstance(req.get("model"), str) or not req["model"]:
            return self.reply(400, {"error": "model is required"})
        msgs = req.get("messages")
        if not isinstance(msgs, list) or not msgs:
            return self.reply(400, {"error": "messages is required"})
        err = bad_request(msgs[0])
        if err:
            return self.reply(400, {"error": err})
        if req.get("stream") is not False:
            return self.reply(400, {"error": "this loopback server only answers stream=false"})
        text = ANSWERS[answered % 2]
        answered += 1
        self.reply(200, {
            "model": req["model"],
            "created_at": "2026-12-18T17:00:00.000000Z",
            "message": {"role": "assistant", "content": text},
            "done_reason": "stop",
            "done": True,
            "total_duration": 1000000,
            "load_duration": 1000,
            "prompt_eval_count": 600,
            "prompt_eval_duration": 1000,
            "eval_count": 9,
            "eval_duration": 1000,
        })

    def log_message(self, *args):
        pass


def main():
    server = ThreadingHTTPServer(("127.0.0.1", int(sys.argv[1])), Handler)

    def stop(*_):
        print("ollama loopback: answered %d requests" % answered, file=sys.stderr)
        sys.exit(0)

    signal.signal(signal.SIGTERM, stop)
    server.serve_forever()


if __name__ == "__main__":
    main()
