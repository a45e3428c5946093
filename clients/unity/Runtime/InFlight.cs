// One request in flight at a time, polled from a frame loop: its latest answer and that
// answer's age. Nothing here blocks or throws into the frame.
using System;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    /// <summary>What InFlight.Poll found.</summary>
    public enum Outcome
    {
        Idle,
        Running,
        Answered,
        Failed,
    }

    public sealed class InFlight<T> where T : class
    {
        readonly Func<double> clock;
        Task<T> pending;
        double answeredAt = double.NegativeInfinity;

        /// <param name="clock">seconds, monotonic</param>
        public InFlight(Func<double> clock) { this.clock = clock; }

        /// <summary>The latest answer, or null before the first.</summary>
        public T Value { get; private set; }

        /// <summary>Seconds since the latest answer came; +Infinity before the first.</summary>
        public double Age { get { return clock() - answeredAt; } }

        /// <summary>The latest failure, or null after an answer.</summary>
        public Exception Error { get; private set; }

        /// <summary>A request is running.</summary>
        public bool Busy { get { return pending != null; } }

        /// <summary>Start <paramref name="start"/> unless one is running; false if one is. A
        /// synchronous failure (a request that cannot be serialised, a disposed client, Unity
        /// refusing a plain http:// URL) counts as started: the next Poll reports it as Failed,
        /// like any other failure, instead of it being lost.</summary>
        public bool TryStart(Func<Task<T>> start)
        {
            if (pending != null) return false;
            try
            {
                pending = start() ?? Failed(new InvalidOperationException("the request started no task"));
            }
            catch (Exception e)
            {
                pending = Failed(e);
            }
            return true;
        }

        static Task<T> Failed(Exception e)
        {
            var failed = new TaskCompletionSource<T>();
            failed.SetException(e);
            return failed.Task;
        }

        /// <summary>Run <paramref name="action"/> on the answer of the request still pending
        /// (not yet collected by Poll) when it comes, on whatever thread finishes it; nothing if
        /// none is pending or it fails. For what must be released after its owner is gone (a
        /// stream that opens after Dispose).</summary>
        public void WhenAnswered(Action<T> action)
        {
            var task = pending;
            if (task == null) return;
            task.ContinueWith(done =>
            {
                if (done.Status == TaskStatus.RanToCompletion && done.Result != null) action(done.Result);
            }, TaskContinuationOptions.ExecuteSynchronously);
        }

        /// <summary>Collect a finished request: Answered (in Value) or Failed (in Error); Running
        /// while it runs; Idle when none was started.</summary>
        public Outcome Poll()
        {
            if (pending == null) return Outcome.Idle;
            if (!pending.IsCompleted) return Outcome.Running;
            var done = pending;
            pending = null;
            if (done.Status == TaskStatus.RanToCompletion)
            {
                Value = done.Result;
                answeredAt = clock();
                Error = null;
                return Outcome.Answered;
            }
            Error = done.IsCanceled ? new OperationCanceledException() : Unwrap(done.Exception);
            return Outcome.Failed;
        }

        static Exception Unwrap(AggregateException e)
        {
            var flat = e.Flatten();
            return flat.InnerExceptions.Count == 1 ? flat.InnerExceptions[0] : flat;
        }
    }
}
