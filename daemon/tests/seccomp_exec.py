"""Runs a command under a seccomp filter that makes the named system calls fail with EPERM,
as systemd's `SystemCallFilter=~…` with `SystemCallErrorNumber=EPERM` does, using libseccomp
(Debian's python3-seccomp), not ecoself's code.

    /usr/bin/python3 seccomp_exec.py SYSCALL[,SYSCALL…] -- COMMAND [ARG…]
"""
import errno
import os
import sys

import seccomp

denied, sep, *command = sys.argv[1:]
assert sep == "--" and command, __doc__
f = seccomp.SyscallFilter(defaction=seccomp.ALLOW)
for name in filter(None, denied.split(",")):
    f.add_rule(seccomp.ERRNO(errno.EPERM), name)
f.load()
os.execv(command[0], command)
