// IHttpTransport over UnityWebRequest: every Unity platform, WebGL included (there the browser's
// fetch does the request, so the service needs --cors-origins for the page's origin).
#if UNITY_5_3_OR_NEWER
using System;
using System.Collections.Generic;
using System.Text;
using System.Threading;
using System.Threading.Tasks;
using UnityEngine.Networking;

namespace Exoserve
{
    /// <summary>Call SendAsync from Unity's main thread, as UnityWebRequest requires (every
    /// ExoserveClient method starts its request before its first await, so calling the client
    /// from a MonoBehaviour is enough). The returned task completes at the timeout or the
    /// cancellation even if Unity's request is still running; that request is then aborted on
    /// the main thread and disposed when it ends.</summary>
    public sealed class UnityWebRequestTransport : IHttpTransport
    {
        public Task<HttpAnswer> SendAsync(string method, string url, string jsonBody,
                                          IDictionary<string, string> headers, TimeSpan timeout,
                                          CancellationToken cancel)
        {
            // Continuations (reading the JSON: 1.9 MB for a full 1000-point trajectory) run on the
            // thread pool, not inside Unity's completed callback on the main thread.
            var done = new TaskCompletionSource<HttpAnswer>(TaskCreationOptions.RunContinuationsAsynchronously);
            if (cancel.IsCancellationRequested)
            {
                done.SetCanceled();
                return done.Task;
            }
            var request = new UnityWebRequest(url, method);
            if (jsonBody != null)
            {
                request.uploadHandler = new UploadHandlerRaw(Encoding.UTF8.GetBytes(jsonBody));
                request.SetRequestHeader("Content-Type", "application/json");
            }
            request.downloadHandler = new DownloadHandlerBuffer();
            if (headers != null)
                foreach (var h in headers) request.SetRequestHeader(h.Key, h.Value);
            // Unity's own timeout is whole seconds: a backstop that ends the request itself.
            request.timeout = Math.Max(1, (int)Math.Ceiling(timeout.TotalSeconds));
            var main = SynchronizationContext.Current;  // Unity's main thread
            var registrations = new CancellationTokenRegistration[2];
            var timer = new CancellationTokenSource(timeout);
            Action<bool> giveUp = cancelled =>
            {
                bool first = cancelled ? done.TrySetCanceled()
                                       : done.TrySetException(new TimeoutException(
                                             method + " " + url + ": no answer within " + timeout.TotalSeconds + " s"));
                if (!first) return;
                SendOrPostCallback abort = _ =>
                {
                    try { request.Abort(); } catch (Exception) { }  // already finished or disposed
                };
                if (main != null) main.Post(abort, null);
                else abort(null);
            };
            registrations[0] = cancel.Register(() => giveUp(true));
            registrations[1] = timer.Token.Register(() => giveUp(false));
            var operation = request.SendWebRequest();
            Action<UnityEngine.AsyncOperation> finished = _ =>
            {
                registrations[0].Dispose();
                registrations[1].Dispose();
                timer.Dispose();
                try
                {
                    if (request.result == UnityWebRequest.Result.ConnectionError)
                        done.TrySetException(new ExoserveException(0, method + " " + url + ": " + request.error));
                    else
                        done.TrySetResult(new HttpAnswer((int)request.responseCode,
                                                         request.downloadHandler.text ?? ""));
                }
                finally { request.Dispose(); }
            };
            if (operation.isDone) finished(operation);
            else operation.completed += finished;
            return done.Task;
        }

        public void Dispose() { }
    }
}
#endif
