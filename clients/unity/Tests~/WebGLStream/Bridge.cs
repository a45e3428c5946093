// The stand-in browser of Tests~/WebGLStream: the calls into browser_stub.c (LD_PRELOADed: the
// jslib's functions, with no network), and Bridge, which gives the stub's sockets a network as a
// browser would: System.Net.WebSockets to the URL the C# side asked for (no header: the key is
// in the URL), its events delivered when Pump runs (on the frame loop's thread, between frames,
// as a browser's event loop runs), and the jslib's timeouts (the connect's and each message's,
// in ms as given: code -1, the socket closed). Used by BrowserStreamChecks.cs and, compiled with
// EXOSERVE_BROWSER_STUB, by Tests~/Lifecycle (the sample as a WebGL player over the stream).
using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.Linq;
using System.Net.WebSockets;
using System.Runtime.InteropServices;
using System.Text;
using System.Threading;
using System.Threading.Tasks;

public static class Browser
{
    [DllImport("__Internal")] public static extern IntPtr StubNextAction();
    [DllImport("__Internal")] public static extern void StubRelease(IntPtr text);
    [DllImport("__Internal")] public static extern void StubOpen(int id);
    [DllImport("__Internal")] static extern void StubMessage(int id, byte[] utf8z);
    [DllImport("__Internal")] static extern void StubClose(int id, int code, byte[] utf8z);
    [DllImport("__Internal")] public static extern int StubInitCalls();
    [DllImport("__Internal")] public static extern int StubLiveBuffers();

    static byte[] Z(string text) { return Encoding.UTF8.GetBytes(text + "\0"); }
    public static void Message(int id, string text) { StubMessage(id, Z(text)); }
    public static void Close(int id, int code, string reason) { StubClose(id, code, Z(reason)); }

    /// <summary>What the C# side asked of the browser: (kind, id, number, text), or null.</summary>
    public static Tuple<string, int, int, string> Next()
    {
        var p = StubNextAction();
        if (p == IntPtr.Zero) return null;
        int n = 0;
        while (Marshal.ReadByte(p, n) != 0) n++;
        var bytes = new byte[n];
        Marshal.Copy(p, bytes, 0, n);
        StubRelease(p);
        var parts = Encoding.UTF8.GetString(bytes).Split(new[] { ' ' }, 4);
        return Tuple.Create(parts[0], int.Parse(parts[1]), int.Parse(parts[2]), parts.Length > 3 ? parts[3] : "");
    }

    public static Tuple<string, int, int, string> Expect(string kind)
    {
        var a = Next();
        if (a == null || a.Item1 != kind)
            throw new Exception("expected a " + kind + " action, got " + (a == null ? "none" : a.Item1 + " " + a.Item4));
        return a;
    }
}

/// <summary>The stand-in browser's sockets: System.Net.WebSockets to the live service, with the
/// jslib's timeouts.</summary>
public sealed class Bridge
{
    sealed class Pending
    {
        public int Id;
        public Task Work;
        public double Until;  // s on the bridge's clock: the jslib's timer
        public int TimeoutMs;
        public bool Connect;
    }

    readonly Dictionary<int, ClientWebSocket> sockets = new Dictionary<int, ClientWebSocket>();
    readonly List<Pending> pending = new List<Pending>();
    readonly Stopwatch clock = Stopwatch.StartNew();
    public readonly List<string> Sent = new List<string>();
    public readonly List<string> Urls = new List<string>();
    public int Timeouts;

    static async Task<string> Exchange(ClientWebSocket ws, string text)
    {
        await ws.SendAsync(new ArraySegment<byte>(Encoding.UTF8.GetBytes(text)), WebSocketMessageType.Text, true,
                           CancellationToken.None);
        var buffer = new byte[65536];
        var answer = new StringBuilder();
        WebSocketReceiveResult r;
        do
        {
            r = await ws.ReceiveAsync(new ArraySegment<byte>(buffer), CancellationToken.None);
            if (r.MessageType == WebSocketMessageType.Close)
                throw new WebSocketException((int)(r.CloseStatus ?? WebSocketCloseStatus.Empty), r.CloseStatusDescription);
            answer.Append(Encoding.UTF8.GetString(buffer, 0, r.Count));
        } while (!r.EndOfMessage);
        return answer.ToString();
    }

    static void Observe(Task t) { t.ContinueWith(x => x.Exception, TaskContinuationOptions.OnlyOnFaulted); }

    void Forget(int id)
    {
        ClientWebSocket ws;
        if (sockets.TryGetValue(id, out ws))
        {
            try { ws.Abort(); } catch (Exception) { }
            sockets.Remove(id);
        }
        foreach (var p in pending.Where(p => p.Id == id).ToList())
        {
            Observe(p.Work);
            pending.Remove(p);
        }
    }

    /// <summary>One turn of the browser's event loop: what the C# side asked, then what came.
    /// </summary>
    public void Pump()
    {
        double now = clock.Elapsed.TotalSeconds;
        Tuple<string, int, int, string> a;
        while ((a = Browser.Next()) != null)
        {
            if (a.Item1 == "connect")
            {
                var ws = new ClientWebSocket();  // no header: the key is in the URL, as from a browser
                sockets[a.Item2] = ws;
                Urls.Add(a.Item4);
                pending.Add(new Pending { Id = a.Item2, Work = ws.ConnectAsync(new Uri(a.Item4), CancellationToken.None),
                                          Until = now + a.Item3 / 1000.0, TimeoutMs = a.Item3, Connect = true });
            }
            else if (a.Item1 == "send")
            {
                Sent.Add(a.Item4);
                pending.Add(new Pending { Id = a.Item2, Work = Exchange(sockets[a.Item2], a.Item4),
                                          Until = now + a.Item3 / 1000.0, TimeoutMs = a.Item3 });
            }
            else if (a.Item1 == "close") Forget(a.Item2);
        }
        foreach (var p in pending.ToList())
        {
            if (!pending.Contains(p)) continue;
            if (!p.Work.IsCompleted)
            {
                if (now <= p.Until) continue;
                Timeouts++;
                Forget(p.Id);
                Browser.Close(p.Id, -1, (p.Connect ? "not open" : "no answer") + " within " + p.TimeoutMs + " ms");
                continue;
            }
            pending.Remove(p);
            if (!sockets.ContainsKey(p.Id)) continue;
            if (p.Work.IsFaulted || p.Work.IsCanceled)
            {
                var w = p.Work.IsFaulted ? p.Work.Exception.InnerException as WebSocketException : null;
                int code = w != null && w.ErrorCode >= 1000 && w.ErrorCode < 5000 ? w.ErrorCode : 1006;
                Forget(p.Id);
                Browser.Close(p.Id, code, w == null ? "" : w.Message);
            }
            else if (p.Connect) Browser.StubOpen(p.Id);
            else Browser.Message(p.Id, ((Task<string>)p.Work).Result);
        }
    }
}
