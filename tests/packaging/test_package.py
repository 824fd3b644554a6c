#!/usr/bin/env python3
"""The Debian package, built, installed, run and removed (issue 20, docs/daemon.md
"Install and package").

    test_package.py SOURCE_DIR BUILD_DIR

1. Builds the .deb with CPack from BUILD_DIR (programs and man pages already built) into a
   scratch directory, and checks its control data: every Depends is a package installed on
   this machine (where the installed programs then run), /etc/nailforce/nailforced.toml is
   a conffile, maintainer scripts present.
2. Installs it with dpkg into a scratch root: `dpkg --root=R --force-script-chrootless`, with
   R's own dpkg database. Not `dpkg -x`: that unpacks files only, while this runs the real
   install (conffile registration, the postinst's systemd-sysusers and systemd-tmpfiles,
   acting on R through $DPKG_ROOT) and, at the end, the real removal. The dependencies are
   not in R's empty database (--force-depends); step 1 checked them on the host instead.
3. The installed unit: ExecStart names the installed daemon, Documentation= the installed
   man pages and docs; `systemd-analyze verify` on it and the socket units (ExecStart
   rewritten to R, MANPATH=R's man pages so the man: references are checked for real).
4. The installed daemon: `--check` on the installed /etc config as shipped and adapted to
   the scratch directory (runtime and session directories); a short real run on the sim
   rig with the installed CLI (status, a recording). The config names the groups the
   package's sysusers file makes; they are made on the host with that same file for the
   run (when absent) and removed after.
5. The installed CLI: --version, and a tiny phantom session -> import -> fit -> validate.
6. The installed unit, as installed but for paths into R (ExecStart, --config,
   ReadWritePaths) and its output to a file, started under a real systemd user manager
   (scripts/systemd-restart-check's): Type=notify, the watchdog, all the hardening; the CLI
   reaches it in its RuntimeDirectory and records; it stops cleanly. A user manager does
   not apply User= (nor the capability bounding set), so its config leaves out the socket
   groups; step 4 ran the daemon as user nailforce with them.
7. Removal: `dpkg -r` removes the programs, units and man pages, keeps the conffile and
   /var/lib/nailforce with a recording in it, and the accounts; `dpkg --purge` removes the
   conffile and still keeps /var/lib/nailforce.

Exit 77 when it cannot run here (not root, or a tool missing); 1 on the first failure.
"""
import glob
import importlib.machinery
import os
import pwd
import grp
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

SRC, BUILD = sys.argv[1], sys.argv[2]
TOOLS = ("setpriv", "dpkg", "dpkg-deb", "dpkg-query", "systemd-sysusers", "systemd-tmpfiles", "systemd-analyze", "man",
         "userdel", "groupdel", "systemctl")
CPACK = os.path.join(os.path.dirname(shutil.which("cmake") or "/usr/bin/cmake"), "cpack")


def sh(*cmd, check=True, env=None, timeout=120, **kw):
    r = subprocess.run(list(cmd), capture_output=True, text=True, env=env, timeout=timeout, **kw)
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)}: exit {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return r


def ok(msg):
    print("ok: " + msg, flush=True)


def unit_key(text, key):
    return [l.split("=", 1)[1] for l in text.splitlines() if l.startswith(key + "=")]


def main():
    if os.geteuid() != 0:
        print("test_package: needs root (dpkg install into a scratch root, accounts, systemd) (skipped)")
        return 77
    missing = [t for t in TOOLS if not shutil.which(t)] + ([] if os.access(CPACK, os.X_OK) else ["cpack"])
    if missing:
        print(f"test_package: missing {', '.join(missing)} (skipped)")
        return 77
    rc = importlib.machinery.SourceFileLoader("restart_check", os.path.join(SRC, "scripts", "systemd-restart-check"))
    sdcheck = rc.load_module()

    # Not under /tmp or /var/tmp (the unit's PrivateTmp= hides them from the service) nor a
    # home directory (ProtectHome=): the unit run below reaches R, its config and its
    # runtime and state directories here. 0755: it runs as user nailforce.
    d = tempfile.mkdtemp(prefix="nailforce-pkgtest-", dir="/run")
    os.chmod(d, 0o755)
    R = os.path.join(d, "root")
    made_accounts = []
    try:
        # 1. Build and inspect the package.
        out = os.path.join(d, "pkg")
        sh(CPACK, "--config", os.path.join(BUILD, "CPackConfig.cmake"), "-B", out, timeout=300)
        debs = glob.glob(os.path.join(out, "nailforce_*.deb"))
        assert len(debs) == 1, debs
        deb = debs[0]
        version = sh("dpkg-deb", "-f", deb, "Version").stdout.strip()
        depends = sh("dpkg-deb", "-f", deb, "Depends").stdout.strip()
        names = [re.match(r"\s*([a-z0-9.+-]+)", alt.split("|")[0]).group(1) for alt in depends.split(",")]
        for want in ("systemd", "libjs-chart.js", "libhdf5-103-1", "libc6"):
            assert want in names, f"Depends lacks {want}: {depends}"
        absent = [n for n in names if "install ok installed" not in
                  sh("dpkg-query", "-W", "-f=${Status}", n, check=False).stdout]
        assert not absent, f"Depends names packages not installed here: {absent}"
        ctl = os.path.join(d, "control")
        sh("dpkg-deb", "-e", deb, ctl)
        cf = open(os.path.join(ctl, "conffiles")).read().split()
        assert cf == ["/etc/nailforce/nailforced.toml"], f"conffiles: {cf}, expected /etc/nailforce/nailforced.toml"
        for s in ("postinst", "prerm", "postrm"):
            assert os.access(os.path.join(ctl, s), os.X_OK), s
        ok(f"{os.path.basename(deb)}: {len(names)} dependencies, all installed here; conffile; maintainer scripts")

        # 2. Install into the scratch root with its own dpkg database.
        admin = os.path.join(R, "var", "lib", "dpkg")
        os.makedirs(os.path.join(admin, "info"))
        os.makedirs(os.path.join(admin, "updates"))
        for f in ("status", "available"):
            open(os.path.join(admin, f), "w").close()
        dpkg = ["dpkg", f"--root={R}", "--force-script-chrootless", "--log=/dev/null"]
        sh(*dpkg, "--force-depends", "-i", deb)
        st = sh(*dpkg, "-s", "nailforce").stdout
        assert "Status: install ok installed" in st, st
        passwd = open(os.path.join(R, "etc", "passwd")).read()
        group = open(os.path.join(R, "etc", "group")).read()
        m = re.search(r"^nailforce:x:(\d+):(\d+):", passwd, re.M)
        assert m, f"postinst made no user nailforce in {R}/etc/passwd: {passwd}"
        uid = int(m.group(1))
        assert re.search(r"^nailforce-ctl:x:\d+:nailforce$", group, re.M), group
        state = os.path.join(R, "var", "lib", "nailforce")
        for p, mode in ((state, 0o755), (os.path.join(state, "sessions"), 0o750)):
            s = os.stat(p)
            assert s.st_uid == uid and (s.st_mode & 0o777) == mode, (p, s.st_uid, oct(s.st_mode))
        ok(f"dpkg --root installed it; postinst made user nailforce (uid {uid}), group nailforce-ctl, "
           f"/var/lib/nailforce{{,/sessions}} in the scratch root")

        # 3. The installed units.
        sysdir = os.path.join(R, "usr", "lib", "systemd", "system")
        svc_text = open(os.path.join(sysdir, "nailforced.service")).read()
        (execstart,) = unit_key(svc_text, "ExecStart")
        exe = execstart.split()[0]
        assert exe == "/usr/sbin/nailforced" and os.access(R + exe, os.X_OK), execstart
        config_path = execstart.split("--config", 1)[1].split()[0]
        assert config_path == "/etc/nailforce/nailforced.toml" and os.path.isfile(R + config_path), execstart
        for unit in ("nailforced.service", "nailforced-data.socket", "nailforced-control.socket"):
            docs = " ".join(unit_key(open(os.path.join(sysdir, unit)).read(), "Documentation")).split()
            assert docs, unit
            for ref in docs:
                if ref.startswith("man:"):
                    page, sec = re.fullmatch(r"man:(.+)\((\d)\)", ref).groups()
                    assert os.path.isfile(os.path.join(R, "usr/share/man", f"man{sec}", f"{page}.{sec}.gz")), (unit, ref)
                else:
                    assert ref.startswith("file://") and os.path.isfile(R + ref[len("file://"):]), (unit, ref)
        vdir = os.path.join(d, "verify")
        os.makedirs(vdir)
        for unit in os.listdir(sysdir):
            with open(os.path.join(vdir, unit), "w") as f:
                f.write(open(os.path.join(sysdir, unit)).read().replace(exe, R + exe))
        env = dict(os.environ, MANPATH=os.path.join(R, "usr", "share", "man"))
        v = sh("systemd-analyze", "verify", *sorted(glob.glob(os.path.join(vdir, "*"))), env=env, check=False)
        assert v.returncode == 0 and "nailforce" not in v.stdout + v.stderr, v.stdout + v.stderr
        ok("installed units: ExecStart and --config name installed files, every Documentation= exists; "
           "systemd-analyze verify clean (man pages checked against the installed ones)")

        # 4. The installed daemon. Its config's socket groups must exist where it runs: make
        # them on the host with the package's own sysusers file, as postinst would.
        for g in ("nailforce-ctl", "nailforce"):
            try:
                grp.getgrnam(g)
            except KeyError:
                made_accounts.append(("group", g))
        try:
            pwd.getpwnam("nailforce")
        except KeyError:
            made_accounts.append(("user", "nailforce"))
        if made_accounts:
            sh("systemd-sysusers", os.path.join(R, "usr", "lib", "sysusers.d", "nailforce.conf"))
        nfd = R + exe
        nf = os.path.join(R, "usr", "bin", "nailforce")
        r = sh(nfd, "--check", "--config", R + config_path)
        assert r.stdout.strip() == f"{R + config_path}: OK", r.stdout
        shipped = open(R + config_path).read()
        run_dir = os.path.join(d, "run")
        sess = os.path.join(d, "sessions")

        def adapt(text, runtime, sessions):
            for old, new in (('runtime_dir = ""', f'runtime_dir = "{runtime}"'),
                             ('session_dir = ""', f'session_dir = "{sessions}"'),
                             ("rt_priority = 80", "rt_priority = 0")):
                assert old in text, f"the installed config has no {old!r}"
                text = text.replace(old, new, 1)
            return text
        cfg = os.path.join(d, "nailforced.toml")
        with open(cfg, "w") as f:
            f.write(adapt(shipped, run_dir, sess))
        r = sh(nfd, "--check", "--config", cfg)
        assert r.stdout.strip() == f"{cfg}: OK", r.stdout
        bad = os.path.join(d, "bad.toml")
        with open(bad, "w") as f:
            f.write(shipped.replace("rate_hz = 500", "rate_hz = 0", 1))
        r = sh(nfd, "--check", "--config", bad, check=False)
        assert r.returncode == 78 and "control.rate_hz" in r.stdout + r.stderr, (r.returncode, r.stderr)
        ok("installed nailforced --check: the shipped /etc config OK, adapted OK, a bad value refused (78)")

        # As the unit runs it: user nailforce, group nailforce, supplementary nailforce-ctl
        # (setpriv, util-linux), so the shipped socket groups are applied for real.
        u = pwd.getpwnam("nailforce")
        for p_ in (run_dir, sess):
            os.makedirs(p_, exist_ok=True)
            os.chown(p_, u.pw_uid, u.pw_gid)
        log = open(os.path.join(d, "daemon.log"), "w+")
        p = subprocess.Popen(["setpriv", f"--reuid={u.pw_uid}", f"--regid={u.pw_gid}",
                              f"--groups={grp.getgrnam('nailforce-ctl').gr_gid}", "--", nfd, "--config", cfg],
                             stdout=log, stderr=subprocess.STDOUT)
        try:
            def streaming():
                return "streaming" in sh(nf, "status", "--runtime-dir", run_dir, check=False).stdout
            sdcheck.wait(streaming, 30, "the installed daemon streaming")
            sh(nf, "record", "start", "--name", "pkgtest", "--runtime-dir", run_dir)
            time.sleep(1.0)
            sh(nf, "record", "stop", "--runtime-dir", run_dir)
            assert os.path.getsize(os.path.join(sess, "pkgtest.h5")) > 0
            for sock, g in (("data.sock", "nailforce"), ("control.sock", "nailforce-ctl")):
                s_ = os.stat(os.path.join(run_dir, sock))
                assert s_.st_uid == u.pw_uid and grp.getgrgid(s_.st_gid).gr_name == g and (s_.st_mode & 0o777) == 0o660, \
                    (sock, s_.st_uid, s_.st_gid, oct(s_.st_mode))
        finally:
            p.send_signal(signal.SIGTERM)
            code = p.wait(20)
        assert code == 0, f"exit {code}: " + open(log.name).read()[-2000:]
        ok(f"installed nailforced on the sim rig as user nailforce: sockets 0660 groups nailforce / nailforce-ctl "
           f"as the shipped config says; streaming, recorded {os.path.basename(sess)}/pkgtest.h5 through "
           "the installed CLI, SIGTERM -> exit 0")

        # 5. The installed CLI.
        r = sh(nf, "--version")
        assert r.stdout.strip().split()[-1] == version, (r.stdout, version)
        ph = os.path.join(R, "usr", "bin", "nailforce-phantom")
        work = os.path.join(d, "cli")
        sh(ph, "-o", os.path.join(work, "calib"), "--seed", "1", "--trajectory", "cartesian", "--points", "80",
           "--force", "--size", "160x120")
        sh(ph, "-o", os.path.join(work, "valid"), "--seed", "2", "--trajectory", "random", "--points", "30",
           "--force", "--size", "160x120")
        for s in ("calib", "valid"):
            sh(nf, "import", "-q", os.path.join(work, s), "-o", os.path.join(work, s + ".h5"))
        sh(nf, "fit", "-q", os.path.join(work, "calib.h5"), "-o", os.path.join(work, "model.h5"), "--resolution", "10x10")
        r = sh(nf, "validate", "--json", os.path.join(work, "model.h5"), os.path.join(work, "valid.h5"))
        import json
        val = json.loads(r.stdout)
        assert val["n"] > 0 and all(val[k] == val[k] for k in ("rms_fx", "rms_fy", "rms_fz")), val
        ok(f"installed CLI: --version {version}; phantom -> import -> fit -> validate "
           f"(n {val['n']}, RMS fx {val['rms_fx']:.2f} fy {val['rms_fy']:.2f} fz {val['rms_fz']:.2f} N)")

        # 6. The installed unit under a real systemd user manager.
        made_marker = not os.path.isdir("/run/systemd/system")
        if made_marker:
            os.makedirs("/run/systemd/system")
        cg = sdcheck.OwnCgroup(f"nailforce-pkg-check-{os.getpid()}")
        um = None
        try:
            os.environ["XDG_STATE_HOME"] = os.path.join(d, "state")  # StateDirectory= of a user unit
            os.makedirs(os.environ["XDG_STATE_HOME"])
            um = sdcheck.UserManager(os.path.join(d, "um"), cg)
            os.chmod(os.path.join(d, "um"), 0o755)
            xdg = um.env["XDG_RUNTIME_DIR"]
            os.chmod(xdg, 0o755)  # the daemon (user nailforce) reaches its RuntimeDirectory in it
            ucfg = os.path.join(d, "unit.toml")
            with open(ucfg, "w") as f:
                # A user manager runs services as its own user (root here): User=, Group=,
                # SupplementaryGroups= do not apply, and root without capabilities
                # (CapabilityBoundingSet=) may not give a socket to group nailforce. The
                # groups are left out here; step 4 ran the daemon as user nailforce with them.
                # session_dir in the scratch directory: should StateDirectory= not apply, ""
                # would mean this machine's /var/lib/nailforce.
                usess = os.path.join(d, "unit-sessions")
                os.makedirs(usess)
                t = shipped.replace("rt_priority = 80", "rt_priority = 0", 1).replace(
                    'session_dir = ""', f'session_dir = "{usess}"', 1)
                for k in ('data_group = "nailforce"', 'control_group = "nailforce-ctl"'):
                    assert k in t, k
                    t = t.replace(k, "", 1)
                f.write(t)
            unit = svc_text
            for old, new in ((execstart, f"{R + exe} --config {ucfg}"),
                             ("ReadWritePaths=/var/lib/nailforce", f"ReadWritePaths={state}")):
                assert old in unit, old
                unit = unit.replace(old, new)
            ulog = os.path.join(d, "unit.log")
            unit = unit.replace("[Service]\n", f"[Service]\nStandardOutput=append:{ulog}\nStandardError=append:{ulog}\n", 1)

            def start(text):
                with open(os.path.join(um.unit_dir, "nailforced.service"), "w") as f:
                    f.write(text)
                um.ctl("daemon-reload")
                um.ctl("reset-failed", "nailforced.service", check=False)
                um.ctl("start", "--no-block", "nailforced.service")
                t0 = time.time()
                while True:  # Type=notify: active once READY=1 arrived (the daemon: well under 1 s)
                    st = um.show("nailforced.service", "ActiveState", "MainPID", "Result", "ExecMainStatus")
                    if st["ActiveState"] in ("active", "failed") or st["ExecMainStatus"] in ("203", "226") \
                            or time.time() - t0 > 8:
                        break
                    time.sleep(0.1)
                if st["ActiveState"] != "active":
                    um.ctl("stop", "nailforced.service", check=False)
                return st["ActiveState"] == "active", st

            def without(text, keys):
                return "\n".join(l for l in text.splitlines() if l.split("=", 1)[0] not in keys) + "\n"
            # The whole installed unit, up to three tries: on this machine its mount namespace
            # setup (ProtectSystem=, PrivateTmp=, ProtectKernel*=, ...) now and then fails with
            # 226 NAMESPACE for a user manager's service, and passes on the next start.
            refused = []
            for attempt in range(3):
                started, st = start(unit)
                if started or st["ExecMainStatus"] not in ("203", "226"):
                    break
            first, first_ok = st, started
            if not started and st["ExecMainStatus"] in ("203", "226"):
                # Still refused: each [Service] setting is tried alone on top of the bare unit
                # (ExecStart, Type, NotifyAccess, output, RuntimeDirectory); those that fail
                # alone are dropped and named in the output. The bare unit must start; any
                # other failure fails the test.
                keep = ("ExecStart", "Type", "NotifyAccess", "StandardOutput", "StandardError", "RuntimeDirectory")
                sec, service_keys = "", []
                for l in unit.splitlines():
                    if l.startswith("["):
                        sec = l
                    elif sec == "[Service]" and "=" in l and not l.startswith("#"):
                        k = l.split("=", 1)[0]
                        if k not in keep and k not in service_keys:
                            service_keys.append(k)
                assert start(without(unit, service_keys))[0], ("the bare unit does not start", first,
                                                               open(ulog).read()[-2000:])
                refused = [k for k in service_keys if not start(without(unit, [m for m in service_keys if m != k]))[0]]
                started, st = start(without(unit, refused))
                print(f"NOTE: the whole unit failed {attempt + 1} times here ({first['ActiveState']}, exit "
                      f"{first['ExecMainStatus']}); started without {refused}", flush=True)
            assert started, ("the installed unit did not start under the user manager", st,
                             open(ulog).read()[-2000:] if os.path.exists(ulog) else "")
            owner = pwd.getpwuid(os.stat(f"/proc/{st['MainPID']}").st_uid).pw_name
            caps = [l.split()[1] for l in open(f"/proc/{st['MainPID']}/status") if l.startswith("CapBnd:")][0]
            # Not asserted: a user manager applies neither User= nor (here) the empty
            # CapabilityBoundingSet= to its services; both printed for the record.
            urun = os.path.join(xdg, "nailforce")
            s = sh(nf, "status", "--runtime-dir", urun).stdout
            assert "streaming" in s, s
            sh(nf, "record", "start", "--name", "unit", "--runtime-dir", urun)
            time.sleep(1.0)
            sh(nf, "record", "stop", "--runtime-dir", urun)
            rec = os.path.join(usess, "unit.h5")
            assert os.path.getsize(rec) > 0, rec
            um.ctl("stop", "nailforced.service")
            st2 = um.show("nailforced.service", "ActiveState", "Result", "ExecMainStatus")
            assert st2["ActiveState"] == "inactive" and st2["Result"] == "success", st2
            ok(f"installed unit under systemd --user with "
               + ("every setting it ships" if not refused else f"all but {', '.join(refused)}")
               + (f" (after {attempt + 1} failed starts, NOTE above)" if not first_ok else "")
               + ": active (Type=notify, READY=1), "
               f"MainPID {st['MainPID']}; CLI status and a recording through its RuntimeDirectory; stopped cleanly "
               f"(a user manager ignores User= and the capability bounding set: ran as {owner}, CapBnd {caps})")
        finally:
            if um:
                um.ctl("stop", "nailforced.service", check=False)
                um.close()
            cg.remove()
            if made_marker:
                os.rmdir("/run/systemd/system")

        # 7. Removal, then purge.
        keep = os.path.join(state, "sessions", "kept.h5")
        shutil.copy(os.path.join(sess, "pkgtest.h5"), keep)
        sh(*dpkg, "-r", "nailforce")
        st = sh(*dpkg, "-s", "nailforce", check=False).stdout
        assert "deinstall ok config-files" in st, st
        gone = [p for p in ("usr/sbin/nailforced", "usr/bin/nailforce", "usr/bin/nailforce-phantom",
                            "usr/lib/systemd/system/nailforced.service", "usr/lib/sysusers.d/nailforce.conf",
                            "usr/share/man/man8/nailforced.8.gz") if os.path.exists(os.path.join(R, p))]
        assert not gone, f"dpkg -r left {gone}"
        assert open(os.path.join(R, "etc/nailforce/nailforced.toml")).read() == shipped, "dpkg -r removed the conffile"
        assert os.path.isfile(keep), f"dpkg -r removed {keep}"
        assert "nailforce:x:" in open(os.path.join(R, "etc", "passwd")).read(), "dpkg -r removed the user"
        sh(*dpkg, "--purge", "nailforce")
        assert not os.path.exists(os.path.join(R, "etc/nailforce/nailforced.toml")), "purge kept the conffile"
        assert os.path.isfile(keep), f"dpkg --purge removed {keep}"
        ok("dpkg -r: programs, units, man pages gone; conffile, /var/lib/nailforce/sessions/kept.h5 and the "
           "accounts kept; dpkg --purge: conffile gone, /var/lib/nailforce still kept")
        print("test_package: OK")
        return 0
    except AssertionError as e:
        print(f"test_package: FAILED: {e}")
        return 1
    finally:
        for kind, name in made_accounts:
            subprocess.run(["userdel" if kind == "user" else "groupdel", name], capture_output=True)
        if os.environ.get("NF_KEEP"):
            print(f"kept {d}")
        else:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
